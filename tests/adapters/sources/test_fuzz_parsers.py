"""Fuzzing the log parsers (.tlog, .bin, .ulg) and the CSV truth source with hypothesis.

Inputs: logs written by the other source tests' writers, the repo's ``samples/c310_paper.tlog``
and the first part of each shared real log (``../shared/logs``, when present), damaged by cut,
flipped, inserted, deleted and duplicated bytes, repeated headers and jumps in the time fields
(format-aware: tlog reception stamps, DataFlash ``TimeUS``, ULog ``timestamp``, CSV ``t_s``).

The invariant, through the real entry points (``make_source`` + the pipeline, the CLI, and
``compare``): a case ends in a clean result or an :class:`AgisimError` — never another
exception, never a hang (each case runs in a forked child with a time limit, which also
catches a crash of a C extension), never a NaN or inf in an output, never an output file or
``*.partial`` left behind when the CLI exits non-zero.

The profile is fixed and derandomized (same cases on every run, no example database) so CI
is deterministic; ``AGISIM_FUZZ_EXAMPLES=N`` multiplies the number of cases and
``AGISIM_FUZZ_RANDOM=1`` (with ``--hypothesis-seed``) draws other ones, for longer local runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import logging
import multiprocessing as mp
import os
import tempfile
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
pytest.importorskip("pymavlink")
pytest.importorskip("pyulog")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from agisim_replay.errors import AgisimError  # noqa: E402

from helpers.logedit import (  # noqa: E402
    TimeField,
    dataflash_fmt_end,
    dataflash_time_fields,
    shift_times,
    tlog_records,
    tlog_time_fields,
    ulog_time_fields,
)
from test_csv_truth import _rows as csv_rows  # noqa: E402
from test_dataflash import rocking_log  # noqa: E402
from test_tlog import WALL0_US, Tlog, att, basic_log, gpi  # noqa: E402
from test_ulog import hover_log  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
LOGS = ROOT / ".." / "shared" / "logs"
SAMPLE = ROOT / "samples" / "c310_paper.tlog"
#: first bytes of each shared log used as a base: the smallest prefix (of 64, 128, 256, 512 KiB)
#: that replays, measured; ~0.2-1.3 s per case
SHARED_PREFIX_KIB = {"quadplane_sitl_ap310.tlog": 64, "usv_gcs_mav.tlog": 128,
                     "copter_real_ap344_crash.bin": 128, "copter_real_ap36dev_hover.bin": 256,
                     "plane_sitl_ap443_soaring.bin": 256, "px4_ascend_test.ulg": 256,
                     "px4_real_vtol_hop.ulg": 256, "px4_sitl_quad_takeoff.ulg": 512,
                     "px4_auterion_quadrotor_local.ulg": 256}
#: a case takes 0.1-2 s here (measured on 2 shared cores); 60 s without an answer is a hang
CASE_TIMEOUT_S = 60.0
N_EXAMPLES = int(os.environ.get("AGISIM_FUZZ_EXAMPLES", "1"))
#: AGISIM_FUZZ_RANDOM=1 (with pytest's --hypothesis-seed=N) draws other cases than CI's fixed ones
FUZZ = dict(derandomize=not os.environ.get("AGISIM_FUZZ_RANDOM"), database=None, deadline=None, print_blob=True,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                   HealthCheck.function_scoped_fixture])
CSV_HEADER = "t_s,lat_deg,lon_deg,h_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,pan_deg,tilt_deg,groll_deg"


# ---------------------------------------------------------------- bases and their time fields
@dataclass
class Base:
    """A good input and where its records' time fields are: (byte offset, kind) per record."""

    name: str
    suffix: str
    data: bytes
    header_end: int  #: bytes of the "header" (tlog: first 3 records, bin: FMT block, ulg: definitions, csv: 1 line)
    times: list[TimeField] = field(default_factory=list)


def _tlog_base(name: str, data: bytes) -> Base:
    recs = tlog_records(data)
    data = data[: recs[-1][1]]  # whole records only
    return Base(name, ".tlog", data, recs[min(3, len(recs) - 1)][0], tlog_time_fields(data))


def _df_base(name: str, path: Path) -> Base:
    data = path.read_bytes()
    return Base(name, ".bin", data, dataflash_fmt_end(data), dataflash_time_fields(path))


def _ulog_base(name: str, data: bytes) -> Base:
    times, first_data = ulog_time_fields(data)
    return Base(name, ".ulg", data, first_data, times)


def _csv_base(name: str, data: bytes) -> Base:
    lines = np.cumsum([len(x) for x in data.splitlines(keepends=True)])
    return Base(name, ".csv", data, int(lines[0]), [(int(a), "csv") for a in lines[:-1]])


def jumpy_tlog() -> Tlog:
    """A tlog whose autopilot clock jumps: a 5 s hole, a repeated stretch, a reboot."""
    t = Tlog()
    t.add(WALL0_US, "HEARTBEAT", type=1, autopilot=3, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3)
    boot = list(range(60_000, 70_000, 250)) + list(range(75_000, 80_000, 250)) + list(range(78_000, 82_000, 250)) \
        + list(range(3_000, 8_000, 250))
    for k, ms in enumerate(boot):
        rx = WALL0_US + 60_000_000 + 250_000 * k + 30_000
        gpi(t, rx, ms, v=(2.0, 0.5, -0.1), alt_m=500.0 + 0.01 * k)
        att(t, rx + 500, ms, rpy=(0.05 * np.sin(k / 5), 0.02, 1.0 + 0.01 * k))
    return t


@pytest.fixture(scope="module")
def bases(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Base]:
    d = tmp_path_factory.mktemp("fuzzbase")
    out: dict[str, Base] = {}
    out["tlog_v2"] = _tlog_base("tlog_v2", basic_log(60).bytes())
    out["tlog_v1"] = _tlog_base("tlog_v1", basic_log(60, v2=False).bytes())
    out["tlog_jumpy"] = _tlog_base("tlog_jumpy", jumpy_tlog().bytes())
    out["c310_sample"] = _tlog_base("c310_sample", SAMPLE.read_bytes()[: 48 * 1024])
    out["df_rocking"] = _df_base("df_rocking", rocking_log(d / "rock.bin", duration_s=12.0))
    out["ulog_hover"] = _ulog_base("ulog_hover", hover_log(d / "hover.ulg", n=60).read_bytes())
    csv = d / "truth.csv"
    np.savetxt(csv, csv_rows(300), delimiter=",", comments="", fmt="%.12g", header=CSV_HEADER)
    out["csv"] = _csv_base("csv", csv.read_bytes())
    if LOGS.is_dir():
        for name, kib in SHARED_PREFIX_KIB.items():
            p = LOGS / name
            if not p.is_file():
                continue
            data = p.read_bytes()[: kib * 1024]
            key = "shared_" + p.stem
            if p.suffix == ".tlog":
                out[key] = _tlog_base(key, data)
            elif p.suffix == ".bin":
                q = d / f"{key}.bin"
                q.write_bytes(data)
                out[key] = _df_base(key, q)
            else:
                out[key] = _ulog_base(key, data)
    # warm up in this process (imports, numba kernels from their cache) so forked cases start hot
    for suffix, key in ((".tlog", "tlog_v2"), (".bin", "df_rocking"), (".ulg", "ulog_hover"), (".csv", "csv")):
        q = d / f"warm{suffix}"
        q.write_bytes(out[key].data)
        with contextlib.redirect_stdout(io.StringIO()):
            _case(str(q), "simulate")
            if suffix == ".bin":
                _case(str(q), "compare")
    return out


# ---------------------------------------------------------------- mutations
FRAC = st.floats(0.0, 1.0, allow_nan=False, exclude_max=True)
#: time field changes (µs): small steps to clock jumps, reboots and wrap-around
DELTA_US = st.sampled_from([-(2**63), -10**13, -86_400 * 10**6, -3_600 * 10**6, -60 * 10**6, -2 * 10**6,
                            -300_000, 250_000, 2 * 10**6, 30 * 10**6, 600 * 10**6, 10**13, 2**63])
BYTE_OP = st.one_of(
    st.tuples(st.just("cut_end"), FRAC),
    st.tuples(st.just("cut_start"), st.integers(1, 4096)),
    st.tuples(st.just("flip"), FRAC, st.integers(0, 7)),
    st.tuples(st.just("flip_burst"), st.integers(0, 2**32 - 1), st.integers(2, 64)),
    st.tuples(st.just("insert"), FRAC, st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("delete"), FRAC, st.integers(1, 512)),
    st.tuples(st.just("duplicate"), FRAC, st.integers(1, 4096)),
    st.tuples(st.just("repeat_header"), FRAC),
)
TIME_OP = st.one_of(
    st.tuples(st.just("time_jump"), FRAC, DELTA_US),  # every record from there on
    st.tuples(st.just("time_spike"), FRAC, DELTA_US),  # one record
)
OPS = st.tuples(st.lists(TIME_OP, max_size=2), st.lists(BYTE_OP, max_size=4)).filter(lambda o: o[0] or o[1])


def _shift_csv_rows(buf: bytearray, rows: list[TimeField], delta_us: int) -> bytearray:
    """``t_s`` (the first column) of the CSV rows starting at ``rows`` moved by ``delta_us``."""
    for at, _ in reversed(rows):  # rows change length: edit from the end, earlier offsets stay right
        end = buf.find(b"\n", at)
        line = bytes(buf[at: end if end >= 0 else len(buf)])
        head, sep, rest = line.partition(b",")
        with contextlib.suppress(ValueError):
            buf[at: at + len(line)] = repr(float(head) + delta_us / 1e6).encode() + sep + rest
    return buf


def mutate(base: Base, ops: tuple[list[Any], list[Any]]) -> bytes:
    """Apply the time-field changes (on the base's record index), then the byte changes."""
    time_ops, byte_ops = ops
    buf = bytearray(base.data)
    for op, frac, delta in time_ops:
        if not base.times:
            continue
        k = int(frac * len(base.times))
        chosen = base.times[k:] if op == "time_jump" else base.times[k:k + 1]
        buf = _shift_csv_rows(buf, chosen, delta) if base.suffix == ".csv" else shift_times(buf, chosen, delta)
    for op in byte_ops:
        n = len(buf)
        if n == 0:
            break
        if op[0] == "cut_end":
            del buf[max(1, int(op[1] * n)):]
        elif op[0] == "cut_start":
            del buf[: min(op[1], n - 1)]
        elif op[0] == "flip":
            buf[int(op[1] * n)] ^= 1 << op[2]
        elif op[0] == "flip_burst":
            rng = np.random.default_rng(op[1])
            for i, b in zip(rng.integers(0, n, op[2]), rng.integers(0, 8, op[2]), strict=True):
                buf[int(i)] ^= 1 << int(b)
        elif op[0] == "insert":
            i = int(op[1] * n)
            buf[i:i] = op[2]
        elif op[0] == "delete":
            i = int(op[1] * n)
            del buf[i: i + op[2]]
        elif op[0] == "duplicate":
            i = int(op[1] * n)
            buf[i:i] = buf[i: i + op[2]]
        elif op[0] == "repeat_header":
            i = int(op[1] * n)
            buf[i:i] = base.data[: base.header_end]
    return bytes(buf)


# ---------------------------------------------------------------- invariants, in a forked child
def _nonfinite(obj: Any, where: str = "") -> list[str]:
    """Names of float arrays in ``obj`` (dataclasses, dicts, arrays) holding NaN or inf."""
    if isinstance(obj, np.ndarray):
        return [where] if obj.dtype.kind in "fc" and not np.all(np.isfinite(obj)) else []
    if isinstance(obj, float):
        return [] if np.isfinite(obj) else [where]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return sum((_nonfinite(getattr(obj, f.name), f"{where}.{f.name}") for f in dataclasses.fields(obj)), [])
    if isinstance(obj, dict):
        return sum((_nonfinite(v, f"{where}[{k!r}]") for k, v in obj.items()), [])
    return []


def _case(path: str, mode: str) -> dict[str, Any]:
    """Run one case; return what happened (the parent asserts)."""
    if mode == "simulate":
        from agisim_replay.pipeline import simulate
        from agisim_replay.plugins import make_source

        src = make_source(path, {})
        desc = src.describe()
        json.dumps(desc, allow_nan=False)  # the MCAP metadata must be strict JSON
        ch = simulate(src, imu_rate_hz=50.0, duration_s=60.0, quiet=True)
        bad = _nonfinite(ch, "chunk")
        return {"status": "ok", "nonfinite": bad, "n": len(ch.t_s)}
    if mode == "cli":
        from agisim_replay.cli import main

        out = os.path.join(os.path.dirname(path), "x.csv")
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = main([path, "--out", out, "--quiet", "--imu-rate", "50", "--duration", "60"])
        left = sorted(f for f in os.listdir(os.path.dirname(path)) if f.startswith("x.csv"))
        nonfinite: list[str] = []
        if rc == 0 and os.path.exists(out):
            data = np.genfromtxt(out, delimiter=",", skip_header=1)
            nonfinite = ["x.csv"] if data.size == 0 or not np.all(np.isfinite(data)) else []
        return {"status": "rc", "rc": rc, "left": left, "stderr": err.getvalue(), "nonfinite": nonfinite}
    if mode == "compare":
        from agisim_replay.commands.compare import compare_log

        result, _ = compare_log(path)
        json.dumps(result, allow_nan=False)
        return {"status": "ok", "nonfinite": []}
    if mode == "_sleep":  # the harness's own tests: a hang, a dying C extension
        import time

        time.sleep(30.0)
    if mode == "_killed":  # as a segfault in a C extension ends the process
        import signal

        os.kill(os.getpid(), signal.SIGKILL)
    raise ValueError(mode)


def _child(conn: Any, path: str, mode: str) -> None:
    logging.disable(logging.CRITICAL)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            out = _case(path, mode)
    except AgisimError as err:
        out = {"status": "refused", "error": str(err), "type": type(err).__name__}
    except BaseException:  # noqa: BLE001 - a crash is what this test looks for
        out = {"status": "crash", "traceback": traceback.format_exc()}
    conn.send(out)
    conn.close()
    os._exit(0)


def _run_in_child(data: bytes, suffix: str, mode: str, timeout_s: float = CASE_TIMEOUT_S) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="agisim-fuzz-") as tmp:
        path = os.path.join(tmp, "case" + suffix)
        with open(path, "wb") as fh:
            fh.write(data)
        ctx = mp.get_context("fork")
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(child, path, mode))
        proc.start()
        child.close()
        try:
            if not parent.poll(timeout_s):
                proc.kill()
                proc.join()
                return {"status": "hang"}
            try:
                out: dict[str, Any] = parent.recv()
            except EOFError:
                out = {"status": "died"}
        finally:
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
        if out.get("status") == "died":
            out["exitcode"] = proc.exitcode
        return out


def check(data: bytes, suffix: str, mode: str) -> dict[str, Any]:
    """Run a case and assert the invariant (see the module docstring)."""
    out = _run_in_child(data, suffix, mode)
    status = out["status"]
    assert status not in ("hang", "died", "crash"), out.get("traceback") or out
    assert not out.get("nonfinite"), f"NaN/inf in the output: {out['nonfinite']}"
    if status == "refused":
        assert "\n" not in out["error"] and out["error"].strip(), out
    if status == "rc":
        lines = out["stderr"].strip().splitlines()
        assert "Traceback" not in out["stderr"], out["stderr"]
        if out["rc"] == 0:
            assert out["left"] == ["x.csv"], out
        else:
            assert out["left"] == [], f"output left behind after exit {out['rc']}: {out['left']}"
            assert lines and lines[-1].startswith("agisim-replay: error: "), out["stderr"]
    return out


# ---------------------------------------------------------------- the tests
def _bases_of(bases: dict[str, Base], suffix: str) -> list[str]:
    return sorted(k for k, b in bases.items() if b.suffix == suffix)


#: what each case runs: mostly the source through the pipeline, some the CLI, some compare
MODES = {".tlog": ("simulate", "simulate", "cli", "compare"), ".bin": ("simulate", "simulate", "cli", "compare"),
         ".ulg": ("simulate", "simulate", "cli", "compare"), ".csv": ("simulate", "cli")}


@pytest.mark.parametrize("suffix", list(MODES))
@settings(max_examples=28 * N_EXAMPLES, **FUZZ)
@given(data=st.data())
def test_fuzz(bases: dict[str, Base], suffix: str, data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(_bases_of(bases, suffix)), label="base")
    ops = data.draw(OPS, label="ops")
    mode = data.draw(st.sampled_from(MODES[suffix]), label="mode")
    check(mutate(bases[name], ops), suffix, mode)


def test_the_harness_tells_hangs_deaths_and_crashes() -> None:
    assert _run_in_child(b"x", ".csv", "_sleep", timeout_s=1.0) == {"status": "hang"}
    died = _run_in_child(b"x", ".csv", "_killed")
    assert died["status"] == "died" and died["exitcode"] != 0
    crash = _run_in_child(b"x", ".csv", "no such mode")
    assert crash["status"] == "crash" and "ValueError: no such mode" in crash["traceback"]
    with pytest.raises(AssertionError):
        check(b"x", ".csv", "no such mode")


def test_every_base_replays(bases: dict[str, Base]) -> None:
    """The fuzz starts from good inputs: each one replays (or is a known refusal)."""
    for name, b in bases.items():
        out = check(b.data, b.suffix, "simulate")
        if name != "shared_px4_auterion_quadrotor_local":  # no global reference: refused (issue 13)
            assert out["status"] == "ok" and out["n"] > 0, (name, out)


@pytest.mark.parametrize("byte", [0, 1, 2, 3])
def test_flipped_tlog_time_stamp_regression(bases: dict[str, Base], byte: int) -> None:
    """The flipped-tlog OverflowError (issue 13): the top bytes of a record's time stamp."""
    b = bases["c310_sample"]
    buf = bytearray(b.data)
    at = b.times[len(b.times) // 2][0]
    buf[at + byte] ^= 0x80
    out = check(bytes(buf), ".tlog", "simulate")
    assert out["status"] == "ok", out


def _flip_in(data: bytes, needle: bytes, at: int, bit: int = 2) -> bytes:
    """``data`` with one bit flipped in byte ``at`` of the first ``needle``."""
    i = data.index(needle) + at
    buf = bytearray(data)
    buf[i] ^= 1 << bit
    return bytes(buf)


@pytest.mark.parametrize("needle,at,mode", [
    (b"TimeUS,DesRoll,Roll", 15, "simulate"),  # ATT's Roll column renamed: a KeyError once
    (b"TimeUS,DesRoll,Roll", 1, "simulate"),  # TimeUS renamed
    (b"TimeUS,Lat,Lng,Alt", 6, "simulate"),  # POS ',' -> '(': 5 columns for 6 fields, a zip() ValueError once
    (b"TimeUS,Name,Value", 8, "simulate"),  # PARM's Name column renamed
    (b"TimeUS,I,Status", 10, "simulate"),  # GPS Status renamed (it only dates the log)
    (b"TimeUS,I,GyrX", 10, "compare"),  # IMU GyrX renamed
])
def test_damaged_fmt_records_regression(bases: dict[str, Base], needle: bytes, at: int, mode: str) -> None:
    """Single flipped bits in a DataFlash log's FMT block (every byte of it was tried: 252 of
    798 flips raised KeyError/ValueError before the fix)."""
    check(_flip_in(bases["df_rocking"].data, needle, at), ".bin", mode)


@pytest.mark.parametrize("needle,at,mode", [
    (b"float x;", 6, "simulate"),  # vehicle_local_position x renamed: a KeyError once
    (b"uint64_t timestamp;uint64_t timestamp_sample;float[4] q", 10, "simulate"),
    (b"float[3] gyro_rad", 10, "compare"),  # sensor_combined gyro renamed
])
def test_damaged_ulog_definitions_regression(bases: dict[str, Base], needle: bytes, at: int, mode: str) -> None:
    """Single flipped bits in a ULog's format definitions (31 of 626 flips raised KeyError)."""
    check(_flip_in(bases["ulog_hover"].data, needle, at), ".ulg", mode)
