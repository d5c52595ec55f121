"""Log formats told by content: what each format's first bytes look like, renamed files, files
whose start is missing, and content of no known kind.

The files are the other source tests' writers' logs (written byte by byte per each format)
and, where present, the shared real logs; the readers that nobody here wrote (pymavlink,
pyulog, DFReader) decide which format a file really is.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")
pytest.importorskip("pyulog")
from agisim_replay.adapters.sources.sniff import sniff_bytes, sniff_file

from agisim_replay.cli import main
from agisim_replay.errors import InputError, UsageError
from agisim_replay.plugins import make_source

from test_dataflash import rocking_log
from test_tlog import basic_log
from test_ulog import hover_log

LOGS = Path(__file__).resolve().parents[3] / ".." / "shared" / "logs"
SUFFIX = {"ulog": ".ulg", "dataflash": ".bin", "tlog": ".tlog"}


def shared(pattern: str) -> list[Path]:
    return sorted(LOGS.glob(pattern)) if LOGS.is_dir() else []


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("sniff")
    return {
        "tlog": basic_log(40).write(d / "v2.tlog"),
        "tlog1": basic_log(40, v2=False).write(d / "v1.tlog"),
        "dataflash": rocking_log(d / "rock.bin", duration_s=10.0),
        "ulog": hover_log(d / "hover.ulg"),
    }


def _kind(name: str) -> str:
    return "tlog" if name.startswith("tlog") else name


def copy_as(src: Path, dst: Path, data: bytes | None = None) -> Path:
    dst.write_bytes(src.read_bytes() if data is None else data)
    return dst


# ---------------------------------------------------------------- good files
def test_each_written_log_is_told_by_its_content(logs: dict[str, Path]) -> None:
    for name, path in logs.items():
        got = sniff_file(str(path))
        assert (got.kind, got.start_missing, got.offset) == (_kind(name), False, 0), name


@pytest.mark.shared_logs
@pytest.mark.skipif(not shared("*"), reason=f"shared logs not found at {LOGS} (needs ../shared beside the repo)")
@pytest.mark.parametrize("path", shared("*.bin") + shared("*.ulg") + shared("*.tlog"), ids=lambda p: p.name)
def test_shared_real_logs_are_told_by_their_content(path: Path) -> None:
    got = sniff_file(str(path))
    assert (got.kind, got.start_missing) == ({".bin": "dataflash", ".ulg": "ulog", ".tlog": "tlog"}[path.suffix],
                                             False)


def test_a_short_tlog_of_whole_records_is_a_tlog(logs: dict[str, Path]) -> None:
    data = logs["tlog"].read_bytes()
    first = 8 + 12 + 9  # HEARTBEAT (v2, 9-byte payload) with its time stamp
    assert sniff_bytes(data[:first], whole_file=True).kind == "tlog"
    # one record and a cut one: the walk reached the end of the file, still a tlog
    assert sniff_bytes(data[:first + 20], whole_file=True).kind == "tlog"


# ---------------------------------------------------------------- renamed files
@pytest.mark.parametrize("kind,suffix", [("dataflash", ".ulg"), ("ulog", ".bin"), ("tlog", ".bin"),
                                         ("dataflash", ".tlog"), ("ulog", ".tlog"), ("tlog1", ".ulg"),
                                         ("dataflash", ".csv")])
def test_a_suffix_that_disagrees_with_the_content_is_one_line(logs: dict[str, Path], tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str], kind: str,
                                                               suffix: str) -> None:
    path = copy_as(logs[kind], tmp_path / f"renamed{suffix}")
    real = _kind(kind)
    name = {"dataflash": "an ArduPilot DataFlash log", "ulog": "a PX4 ULog", "tlog": "a MAVLink telemetry log"}[real]
    want = {".ulg": "a PX4 ULog", ".bin": "an ArduPilot DataFlash log", ".tlog": "a MAVLink telemetry log",
            ".csv": "a CSV truth file"}[suffix]
    with pytest.raises(InputError) as err:
        make_source(str(path), {})
    assert str(err.value) == f"{path}: this looks like {name}, not {want} (rename it {SUFFIX[real]})"
    out = tmp_path / "x.csv"
    assert main([str(path), "--out", str(out), "--quiet"]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"agisim-replay: error: {err.value}"]
    assert not out.exists() and not Path(str(out) + ".partial").exists()


def test_an_unknown_suffix_names_the_format_it_holds(logs: dict[str, Path], tmp_path: Path) -> None:
    path = copy_as(logs["ulog"], tmp_path / "flight.dat")
    with pytest.raises(UsageError, match=r"unknown source .*flight\.dat.*it looks like a PX4 ULog \(rename it \.ulg\)"):
        make_source(str(path), {})
    text = tmp_path / "notes.dat"
    text.write_text("nothing to see\n")
    with pytest.raises(UsageError) as err:
        make_source(str(text), {})
    assert "looks like" not in str(err.value)


def test_the_renamed_file_reads_once_renamed_back(logs: dict[str, Path], tmp_path: Path) -> None:
    # the sniff agrees with the reader: the same bytes under the suggested suffix replay
    path = copy_as(logs["dataflash"], tmp_path / "renamed.ulg")
    with pytest.raises(InputError, match=r"rename it \.bin"):
        make_source(str(path), {})
    fixed = copy_as(path, tmp_path / "renamed.bin")
    assert len(list(make_source(str(fixed), {}).segments())) == 1


# ---------------------------------------------------------------- start missing
@pytest.mark.parametrize("cut", [1, 7, 16, 17, 200, 5000])
def test_a_ulog_without_its_start_is_told_apart(logs: dict[str, Path], tmp_path: Path, cut: int) -> None:
    from pyulog import ULog

    data = logs["ulog"].read_bytes()
    path = copy_as(logs["ulog"], tmp_path / "cut.ulg", data[cut:])
    with pytest.raises(Exception):  # noqa: B017 - pyulog, the PX4 reader, cannot read it either
        ULog(str(path))
    with pytest.raises(InputError) as err:
        make_source(str(path), {})
    msg = str(err.value)
    assert msg.startswith(f"{path}: the start of the file is missing: no ULog header") and "\n" not in msg
    assert "formats they need are lost" in msg


def test_a_ulog_with_a_damaged_magic_says_damaged(logs: dict[str, Path], tmp_path: Path) -> None:
    data = bytearray(logs["ulog"].read_bytes())
    data[0] ^= 0x10
    path = copy_as(logs["ulog"], tmp_path / "magic.ulg", bytes(data))
    with pytest.raises(InputError, match=r"the start of the file is damaged: its 16-byte header does not hold"):
        make_source(str(path), {})


@pytest.mark.parametrize("cut", [3, 50, 700])
def test_a_dataflash_log_without_its_fmt_records_is_told_apart(logs: dict[str, Path], tmp_path: Path,
                                                               cut: int) -> None:
    data = logs["dataflash"].read_bytes()
    path = copy_as(logs["dataflash"], tmp_path / "cut.bin", data[cut:])
    with pytest.raises(InputError) as err:
        make_source(str(path), {})
    msg = str(err.value)
    assert msg.startswith(f"{path}: the start of the file is missing: ") and "\n" not in msg
    assert "formats of its messages are lost" in msg
    # straight after a message: the file begins with a message head that is not FMT
    fmt_end = data.index(b"\xa3\x95\x40")  # PARM (id 64): the first message after the FMT block
    path2 = copy_as(logs["dataflash"], tmp_path / "nofmt.bin", data[fmt_end:])
    with pytest.raises(InputError, match=r"the start of the file is missing: .* begins with message id 64"):
        make_source(str(path2), {})


@pytest.mark.parametrize("v2", [True, False])
@pytest.mark.parametrize("cut", [1, 8, 13])
def test_a_tlog_starting_mid_packet_reads_from_its_first_whole_record(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, cut: int, v2: bool) -> None:
    from pymavlink import mavutil

    log = basic_log(40, v2=v2)
    data = log.bytes()
    first = 8 + len(log.recs[0][2])  # the HEARTBEAT record
    path = tmp_path / "cut.tlog"
    path.write_bytes(data[cut:])
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        src = make_source(str(path), {})
    assert [r.message for r in caplog.records if "start" in r.message] == [
        f"{path}: the start of the file is missing: no whole tlog record before byte {first - cut}; "
        "reading from there"]
    # every whole record after the cut is read: pymavlink on the file from that byte agrees
    rest = tmp_path / "rest.tlog"
    rest.write_bytes(data[first:])
    conn = mavutil.mavlink_connection(str(rest), dialect="ardupilotmega")
    n_ref = 0
    while (m := conn.recv_msg()) is not None:
        n_ref += m.get_type() != "BAD_DATA"
    conn.close()
    assert src.tl.n_messages == n_ref == 80
    ref = make_source(str(rest), {})  # the same records, without the cut one
    np.testing.assert_array_equal(src.nav.att.t_s, ref.nav.att.t_s)
    np.testing.assert_array_equal(src.nav.pos.values, ref.nav.pos.values)


# ---------------------------------------------------------------- other content
@pytest.mark.parametrize("suffix,begins", [
    (".ulg", "a PX4 ULog begins with the magic 'ULog' 01 12 35"),
    (".bin", "an ArduPilot DataFlash log begins with its FMT records (a3 95 80)"),
    (".tlog", "a MAVLink telemetry log begins with a record of an 8-byte big-endian time stamp"),
])
def test_unknown_content_names_what_was_expected(tmp_path: Path, suffix: str, begins: str) -> None:
    path = tmp_path / f"doc{suffix}"
    path.write_bytes(b"%PDF-1.4 not a log\n" * 100)
    with pytest.raises(InputError) as err:
        make_source(str(path), {})
    msg = str(err.value)
    assert msg.startswith(f"{path}: not a") and "it begins with '%PDF-1.4' = 25 50 44 46 2d 31 2e 34" in msg
    assert begins in msg and "\n" not in msg


def test_random_bytes_are_no_format() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        head = bytes(rng.integers(0, 256, 65536, dtype=np.uint8))
        assert sniff_bytes(head).kind is None


def test_a_raw_mavlink_stream_is_named(logs: dict[str, Path], tmp_path: Path) -> None:
    log = basic_log(10)
    raw = b"".join(p for _, _, p in sorted(log.recs))
    path = tmp_path / "raw.tlog"
    path.write_bytes(raw)
    with pytest.raises(InputError, match=r"this looks like a raw MAVLink stream \(packets without the tlog's "
                                         r"time stamps\), not a MAVLink telemetry log"):
        make_source(str(path), {})


def test_empty_and_missing_files_keep_their_own_errors(tmp_path: Path) -> None:
    empty = tmp_path / "e.ulg"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="is empty"):
        make_source(str(empty), {})
    with pytest.raises(InputError, match="cannot read"):
        make_source(str(tmp_path / "none.bin"), {})
