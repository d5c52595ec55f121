"""Estimator events injected into clean real logs are removed from the replayed truth.

Each case injects one event into a copy of a log (tests/helpers/inject.py: the stretch before
``t_e`` is made wrong by the negative of the event, as a reset looks in a log) and replays the
copy and the original with a body-mounted, error-free IMU. Around the event (±5 s) the two
must agree — gyro within 1e-3 rad/s RMS, specific force within 0.05 m/s² RMS — and one warning
line must name the event; the truth's velocity must agree within 0.05 m/s too. Each case also
checks that the injection matters: replayed as logged (the repair switched off), one of the
three comparisons fails by a factor of four.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.helpers.inject import inject_dataflash, inject_tlog, inject_ulog

ROOT = Path(__file__).resolve().parents[3]
LOGS = ROOT / ".." / "shared" / "logs"
SAMPLE_TLOG = ROOT / "samples" / "c310_paper.tlog"

#: the issue's bounds over ±5 s around the event: a removed event leaves only the rounding of
#: its estimated delta (detected: the gyro-integration noise of one interval, < 0.1°, i.e.
#: < 2e-3 x the horizontal acceleration in f) and the resampler's edge effects (none: the data
#: after the fix equal the clean data to float precision where a record gives the delta)
GYRO_RMS = 1e-3  # rad/s
F_RMS = 0.05  # m/s²
#: the truth's velocity too: a position step left in pulls the position onto it over ~30 s
#: (DESIGN §4), i.e. metres per second of false velocity; removed, what remains is the pull's
#: share of the delta's rounding
V_RMS = 0.05  # m/s

RUN: dict[str, Any] = dict(gimbal="off", imu="none", imu_rate_hz=100.0, kinematics="exact")


def shared(name: str) -> Path:
    path = LOGS / name
    if not path.is_file():
        pytest.skip(f"{name} not found in {LOGS} (needs ../shared beside the repo)")
    return path


def replay(path: Path, **opts: Any) -> Any:
    from agisim_replay.pipeline import simulate

    return simulate(str(path), source_options=opts, **RUN)


def window_rms(a: Any, b: Any, t_e: float, half: float = 5.0) -> tuple[float, float, float]:
    """RMS gyro, specific-force and platform-velocity differences of two replays over
    [t_e - half, t_e + half]."""
    ta, tb = np.round(a.t_s, 6), np.round(b.t_s, 6)
    common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    sel = np.abs(common - t_e) <= half
    assert np.sum(sel) > 100, "the replays do not share the event window"
    ia, ib = ia[sel], ib[sel]
    dw = a.true.omega_ibI_bI[ia] - b.true.omega_ibI_bI[ib]
    df = a.true.f_ibI_bI[ia] - b.true.f_ibI_bI[ib]
    dv = a.platform.v_n[ia] - b.platform.v_n[ib]
    return tuple(float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) for d in (dw, df, dv))  # type: ignore[return-value]


def check(clean: Any, injected: Path, t_e: float, words: str, size: float, caplog: pytest.LogCaptureFixture,
          monkeypatch: pytest.MonkeyPatch, tol: float = 0.5, noise_dt_s: float | None = None, **opts: Any) -> None:
    """``noise_dt_s``: the attitude interval of a noisy log, whose detected heading delta is
    uncertain by the local noise sigma the note line states; that error, over one interval,
    reads as sigma/dt for dt, i.e. sigma/sqrt(dt W) RMS over the W = 10 s window: the gyro
    bound is then the larger of the issue's and three times that."""
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        caplog.clear()
        fixed = replay(injected, **opts)
    lines = [r.getMessage() for r in caplog.records if "removed" in r.getMessage()]
    # "t = 16.00 s: height reset of +500.00 m removed (...)": the event, at its time, its size
    # within what the detector can resolve (a detected delta carries the residual of one
    # interval: 0.14° / 0.14 m local noise on the real copter)
    pattern = re.compile(r"t = ([0-9.]+)(?: to [0-9.]+)? s: " + re.escape(words) + r" ([+-]?[0-9.]+)")
    named = [(float(m.group(1)), float(m.group(2))) for m in map(pattern.search, lines) if m]
    named = [(t, x) for t, x in named if abs(t - t_e) < 0.6]
    assert len(named) == 1 and named[0][1] == pytest.approx(size, abs=tol), lines
    gyro_bound = GYRO_RMS
    if noise_dt_s is not None:
        sigma = np.radians(float(re.search(r"local noise ([0-9.]+)°", "".join(lines)).group(1)))  # type: ignore[union-attr]
        gyro_bound = max(GYRO_RMS, 3.0 * sigma / np.sqrt(noise_dt_s * 10.0))
    w, f, v = window_rms(fixed, clean, t_e)
    assert w < gyro_bound and f < F_RMS and v < V_RMS, (w, f, v, gyro_bound)
    # the injection matters: replayed as logged, the event reads as motion
    from agisim_replay.adapters.sources._logcommon import LogSource

    monkeypatch.setattr(LogSource, "repair_nav", lambda self: None)
    raw = replay(injected, **opts)
    monkeypatch.undo()
    w_raw, f_raw, v_raw = window_rms(raw, clean, t_e)
    assert w_raw > 4 * GYRO_RMS or f_raw > 4 * F_RMS or v_raw > 4 * V_RMS, (w_raw, f_raw, v_raw)


# ------------------------------------------------------------------ ULog (PX4)
ULOG = "px4_sitl_quad_takeoff.ulg"  # SITL quad in the air 11-25 s; resets only at 0.9 s and 21.1 s (0.1°)
ULOG_T = 16.0


@pytest.fixture(scope="module")
def ulog_clean() -> Any:
    return replay(shared(ULOG))


@pytest.mark.shared_logs
@pytest.mark.parametrize("markers", [True, False], ids=["with-reset-counters", "no-marker"])
def test_ulog_yaw_reset(tmp_path: Path, ulog_clean: Any, markers: bool, caplog: pytest.LogCaptureFixture,
                        monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "yaw.ulg"
    t_e = inject_ulog(shared(ULOG), out, ULOG_T, yaw_deg=20.0, markers=markers)
    check(ulog_clean, out, t_e, "yaw reset of" if markers else "heading jump of", 20.0, caplog, monkeypatch)


@pytest.mark.shared_logs
@pytest.mark.parametrize("markers", [True, False], ids=["with-reset-counters", "no-marker"])
def test_ulog_height_step(tmp_path: Path, ulog_clean: Any, markers: bool, caplog: pytest.LogCaptureFixture,
                          monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "z.ulg"
    t_e = inject_ulog(shared(ULOG), out, ULOG_T, height_m=500.0, markers=markers)
    check(ulog_clean, out, t_e, "height reset of" if markers else "height step of", 500.0, caplog, monkeypatch)


@pytest.mark.shared_logs
def test_ulog_reference_latitude_step(tmp_path: Path, ulog_clean: Any, caplog: pytest.LogCaptureFixture,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "ref.ulg"
    t_e = inject_ulog(shared(ULOG), out, ULOG_T, ref_lat_deg=10.0)
    check(ulog_clean, out, t_e, "reference change of", 10.0, caplog, monkeypatch, tol=1e-6)


@pytest.mark.shared_logs
@pytest.mark.parametrize("markers", [True, False], ids=["with-reset-counters", "no-marker"])
def test_ulog_horizontal_jump(tmp_path: Path, ulog_clean: Any, markers: bool, caplog: pytest.LogCaptureFixture,
                              monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "xy.ulg"
    t_e = inject_ulog(shared(ULOG), out, ULOG_T, north_m=50.0, markers=markers)
    words = "horizontal position reset of" if markers else "horizontal position jump of"
    check(ulog_clean, out, t_e, words, 50.0, caplog, monkeypatch)


#: the detectors' words and sizes of the injected events
WORDS = {"yaw": ("heading jump of", 20.0), "height": ("height step of", 500.0),
         "north": ("horizontal position jump of", 50.0)}


# ------------------------------------------------------------------ tlog (the repo's C310 sample)
TLOG_T_BOOT = 120.0 + 100.0  # boot time of flight time 100 s (the sample's BOOT_S = 120 s): climbing


@pytest.fixture(scope="module")
def tlog_clean() -> Any:
    return replay(SAMPLE_TLOG)


def _tlog_t(t_boot: float) -> float:
    """Source time (s since the tlog's first message) of a boot time of the sample."""
    from agisim_replay.plugins import make_source

    src = make_source(str(SAMPLE_TLOG), {})
    try:
        return t_boot + float(src._ep_off[0])
    finally:
        src.close()


@pytest.mark.parametrize("event", ["yaw", "height", "north"])
def test_tlog_events_without_markers(tmp_path: Path, tlog_clean: Any, event: str, caplog: pytest.LogCaptureFixture,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / f"{event}.tlog"
    kw = {"yaw": {"yaw_deg": 20.0}, "height": {"height_m": 500.0}, "north": {"north_m": 50.0}}[event]
    inject_tlog(SAMPLE_TLOG, out, TLOG_T_BOOT, **kw)
    words, size = WORDS[event]
    check(tlog_clean, out, _tlog_t(TLOG_T_BOOT), words, size, caplog, monkeypatch)


# ------------------------------------------------------------------ DataFlash
#: (log, event time, attitude interval of a noisy log): the SITL plane (ATT is the simulator's
#: state, AHRS_EKF_TYPE=10: local yaw noise < 0.02°) cruising at 30 s, and a real ArduCopter
#: hovering at 150 s (DCM attitude at 10 Hz, local yaw noise 0.14°: see ``check``)
BINS = [("plane_sitl_ap443_soaring.bin", 30.0, None), ("copter_real_ap36dev_hover.bin", 150.0, 0.1)]
_bin_clean: dict[str, Any] = {}


@pytest.mark.shared_logs
@pytest.mark.parametrize("event", ["yaw", "height", "north"])
@pytest.mark.parametrize(("name", "t_e", "noise_dt"), BINS, ids=[b[0].split("_")[0] + "-" + b[0].split("_")[1] for b in BINS])
def test_dataflash_events_without_markers(tmp_path: Path, name: str, t_e: float, noise_dt: float | None, event: str,
                                          caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    src = shared(name)
    if name not in _bin_clean:
        _bin_clean[name] = replay(src)
    out = tmp_path / f"{event}.bin"
    kw = {"yaw": {"yaw_deg": 20.0}, "height": {"height_m": 500.0}, "north": {"north_m": 50.0}}[event]
    inject_dataflash(src, out, t_e, **kw)
    words, size = WORDS[event]
    check(_bin_clean[name], out, t_e, words, size, caplog, monkeypatch,
          noise_dt_s=noise_dt if event == "yaw" else None)


def test_the_events_reach_the_mcap_metadata(tmp_path: Path) -> None:
    import json

    from mcap.reader import make_reader

    from agisim_replay.pipeline import RunConfig, run

    out_log = tmp_path / "height.tlog"
    inject_tlog(SAMPLE_TLOG, out_log, TLOG_T_BOOT, height_m=500.0)
    target = tmp_path / "sim.mcap"
    run(RunConfig(source=str(out_log), outputs=[str(target)], imu_rate_hz=50.0, start_s=90.0, duration_s=20.0,
                  quiet=True))
    with target.open("rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    source = json.loads(meta["agisim-replay"]["source"])
    events = [e for e in source["nav_events"] if e["kind"] == "height"]
    assert len(events) == 1 and "+500.0 m" in events[0]["what"] and "GLOBAL_POSITION_INT" in events[0]["how"]
