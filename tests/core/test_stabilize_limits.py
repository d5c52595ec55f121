"""The stabilise loop's limits: counted per joint axis, reported in the run summary, warned
about, written into the MCAP metadata (read back with the ``mcap`` library)."""

from __future__ import annotations

import json
import logging
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agisim_replay.pipeline import RunConfig, Simulation, run
from agisim_replay.records import concat_chunks

from helpers.motions import Rocking

TURN = "synthetic:turn?duration=6&bank=0"  # a flat 3°/s turn: NED hold turns the pan at -3°/s
TURN_RATE = math.radians(3.0)


def run_turn(tmp_path: Path, **opts: object) -> dict:
    cfg = RunConfig(source=TURN, outputs=[str(tmp_path / "run.mcap")], gimbal="stabilize", gimbal_options=dict(opts),
                    imu="none", quiet=True, overwrite=True)
    return run(cfg)


def test_a_pan_slower_than_the_turn_rides_its_rate_limit(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    rate_max = 0.5 * TURN_RATE  # the pan cannot follow the turn: at the limit once it got there
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        summary = run_turn(tmp_path, bandwidth_hz=5.0, rate_max_rps=rate_max)
    g = summary["gimbal"]
    n = summary["samples"]
    assert g["samples"] == n == 1200
    # the pan starts at the commanded -3°/s, is cut to the limit at once and stays there
    # (the attitude error only grows); tilt and roll never move
    assert g["rate_limit"][0] >= n - 2 and g["rate_limit"][1:] == [0, 0]
    assert g["travel_limit"] == [0, 0, 0] and g["torque_limit"] == [0, 0, 0]
    assert any(m.startswith("gimbal stabilize: samples at a limit") and f"rate {g['rate_limit'][0]}/0/0" in m
               for m in summary["messages"])
    assert any(w.startswith("gimbal pan at its rate limit (0.0261799 rad/s) for 6.0 s") for w in summary["warnings"])
    assert any(r.getMessage().startswith("gimbal pan at its rate limit") for r in caplog.records)
    # the metadata of the MCAP file, read by the mcap library: the same counts
    from mcap.reader import make_reader

    with open(tmp_path / "run.mcap", "rb") as fh:
        meta = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    assert json.loads(meta["agisim-replay.run"]["report"])["gimbal"] == g


def test_counts_are_the_samples_where_the_rate_sits_at_the_limit() -> None:
    # independent of the flags: the emitted joint rate equals -rate_max from the first cut on
    rate_max = 0.5 * TURN_RATE
    sim = Simulation(RunConfig(source=TURN, gimbal="stabilize", imu="none",
                               gimbal_options={"bandwidth_hz": 5.0, "rate_max_rps": rate_max}))
    c = concat_chunks(list(sim.chunks()))
    rate = c.extra["gimbal_rate_rps"][:, 0]
    at_limit = np.isclose(rate, -rate_max, rtol=0, atol=1e-12)
    # the acceleration decided at sample k is cut when the rate at k + 1 is the limit
    assert sim.profile.report()["rate_limit"][0] == int(at_limit[1:].sum()) + 1  # type: ignore[attr-defined]
    # (the loop starts at the commanded rate; from the first decision on it is within the limit)
    assert np.abs(rate[1:]).max() <= rate_max + 1e-15


def test_a_short_tilt_travel_is_ridden_and_a_weak_motor_saturates() -> None:
    # the rocking turn pitches 1° ± 2°: holding the sensor level asks the tilt for -3°..+1°;
    # with the stops at ±1.5° the joint rides the lower one in every cycle. A 0.2 rad/s² motor
    # cannot give the 5 Hz loop the ~1 rad/s² it asks for to follow the rocking
    stop = math.radians(1.5)
    opts = dict(bandwidth_hz=5.0, angle_min_deg=[-1e9, -1.5, -60], angle_max_deg=[1e9, 1.5, 60], accel_max_rps2=0.2)
    sim = Simulation(RunConfig(source="", gimbal="stabilize", imu="none", gimbal_options=opts), Rocking(6.0))
    c = concat_chunks(list(sim.chunks()))
    g = sim.profile.report()  # type: ignore[attr-defined]
    tilt, rate = c.gimbal_rad[:, 1], c.extra["gimbal_rate_rps"][:, 1]
    assert tilt.min() >= -stop - 1e-9  # the braking bound keeps the joint inside the stop
    assert np.count_nonzero(tilt < -stop + 1e-6) > 0.1 * len(c)  # and it sits there for a while
    # independently of the flags: where the travel bound cut the step decided at sample k, the
    # next rate is that bound (reach the stop within one step, or brake at the motor's limit)
    dt, a_max = 1.0 / 200.0, 0.2
    room_lo, room_hi = np.maximum(tilt + stop, 0.0), np.maximum(stop - tilt, 0.0)
    lo = np.maximum(-2.0 * room_lo / dt - rate, -np.sqrt(2.0 * a_max * room_lo))
    hi = np.minimum(2.0 * room_hi / dt - rate, np.sqrt(2.0 * a_max * room_hi))
    cut = np.isclose(rate[1:], lo[:-1], rtol=0, atol=1e-12) | np.isclose(rate[1:], hi[:-1], rtol=0, atol=1e-12)
    assert cut.sum() > 0.1 * len(c)
    assert g["travel_limit"][1] - int(cut.sum()) in (0, 1)  # (the last sample's cut shows in no rate)
    assert g["torque_limit"][1] > 0 and g["torque_limit"][2] > 0
    # the warnings say so per axis: the stop and the motor
    warnings = sim.profile.run_warnings()  # type: ignore[attr-defined]
    tilt = next(w for w in warnings if w.startswith("gimbal tilt"))
    assert "at its travel stop (-1.5°/1.5°)" in tilt
    assert f"at its torque limit (0.2 rad/s², the stabilise loop saturated) for {g['torque_limit'][1] * dt:.1f} s" in tilt


def test_a_weak_motor_saturates_the_loop_on_a_step(tmp_path: Path) -> None:
    # a 5° tilt step with 0.5 rad/s² asks the motor for more than it has (the 5 Hz loop wants
    # ~ω_n² · 5° ≈ 86 rad/s² at the step): saturated until the joint has caught up
    summary = run_turn(tmp_path, bandwidth_hz=5.0, accel_max_rps2=0.5, step_deg=[0, 5, 0], step_at_s=2.0)
    g = summary["gimbal"]
    assert g["torque_limit"][0] == g["torque_limit"][2] == 0 and g["torque_limit"][1] > 100
    assert g["integrator_limit"][1] > 0 and g["rate_limit"] == g["travel_limit"] == [0, 0, 0]
    (w,) = summary["warnings"]
    # it starts at the step (2.0 s) and lasts as long as the counts say
    assert w.startswith(f"gimbal tilt at its torque limit (0.5 rad/s², the stabilise loop saturated) for "
                        f"{g['torque_limit'][1] / 200:.1f} s, with its rate-loop integrator at the clamp for "
                        f"{g['integrator_limit'][1] / 200:.1f} s")
    assert "from t = 2.0 s" in w


def test_ideal_servos_report_zero_and_warn_nothing(tmp_path: Path) -> None:
    summary = run_turn(tmp_path, bandwidth_hz=5.0)
    g = summary["gimbal"]
    assert all(g[k] == [0, 0, 0] for k in ("rate_limit", "travel_limit", "torque_limit", "integrator_limit"))
    assert summary["warnings"] == []
    assert any("rate 0/0/0, travel 0/0/0" in m for m in summary["messages"])


def test_open_loop_profiles_report_no_gimbal_limits(tmp_path: Path) -> None:
    summary = run(RunConfig(source="synthetic:turn?duration=1", outputs=["null:"], quiet=True))
    assert summary["gimbal"] is None and summary["warnings"] == []


def test_the_cli_prints_the_counts_and_the_warning(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "agisim_replay", TURN, "--gimbal", "stabilize", "--imu", "none",
                          "--gimbal-opt", f"rate_max_rps={0.5 * TURN_RATE}", "--out", "null:"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "agisim-replay: gimbal stabilize: samples at a limit (pan/tilt/roll of 1200): rate " in out.stderr
    assert "agisim-replay: gimbal pan at its rate limit (0.0261799 rad/s) for 6.0 s" in out.stderr
