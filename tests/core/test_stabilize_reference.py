"""The compiled stabilise loop against the plain per-sample reference loop (tests/reference/).

* ``chain="core"``: the reference steps sample by sample through the package's public stage
  functions (exact_chain, exact_rates, apply_errors on a one-row chunk) with its own controller
  and servo in Python floats; the compiled kernel must give the same bits — signals, angles,
  rates and the limit flags it counts — whatever the chunking, with every error process, the
  torque lag, friction with stiction, rate and travel limits, a mounting and a target.
* ``chain="reference"``: the reference's own rigid-body chain (ref_gimbal_kinematics, numpy
  on 3-vectors): agreement to rounding.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from agisim_replay.core.imu_errors import initial_carry
from agisim_replay.core.stabilize import LIMITS
from agisim_replay.pipeline import RunConfig, Simulation
from agisim_replay.records import concat_chunks

from helpers.motions import Rocking
from reference.ref_stabilize import stabilize_loop

REAL = dict(bandwidth_hz=5.0, damping=0.7, servo_bw_hz=30.0, accel_max_rps2=100.0, rate_max_rps=3.0,
            viscous_per_s=1.0, coulomb_rps2=0.5, angle_min_deg=[-1e9, -120, -60], angle_max_deg=[1e9, 30, 60])
#: servos that hit every limit: slow, weak, short travel, strong friction
HARD = dict(bandwidth_hz=8.0, damping=0.6, servo_bw_hz=10.0, accel_max_rps2=2.0, rate_max_rps=0.04,
            viscous_per_s=3.0, coulomb_rps2=1.5, angle_min_deg=[-1e9, -3, -2], angle_max_deg=[1e9, 2, 1])

CASES: dict[str, dict[str, Any]] = {
    "servos, consumer MEMS (Gauss-Markov, random walks, quantisation), short chunks": dict(
        source=lambda: Rocking(4.0), gimbal="stabilize", gimbal_options=REAL, imu="consumer-mems", seed=5, chunk_s=1.3),
    "every limit, tactical, mounting and IMU lever arm": dict(
        source=lambda: Rocking(4.0), gimbal="stabilize", gimbal_options=HARD, imu="tactical", seed=2, chunk_s=1.0,
        geometry={"l_gRbI_gR": [0.02, -0.01, 0.03], "C_bI_gR": [[0, -1, 0], [1, 0, 0], [0, 0, 1]]}),
    "target mode, horizon roll, paper-table2 at 400 Hz": dict(
        source=lambda: "synthetic:turn?duration=3", gimbal="stabilize:32.0,52.04,0",
        gimbal_options={**REAL, "roll": "horizon"}, imu="paper-table2", seed=1, imu_rate_hz=400.0),
    "ideal servos, no IMU errors, a step": dict(
        source=lambda: "synthetic:static?duration=3", gimbal="stabilize", imu="none",
        gimbal_options=dict(bandwidth_hz=2.0, damping=0.5, step_deg=[10, -5, 3], step_at_s=0.5)),
}


def _config(case: dict[str, Any]) -> tuple[RunConfig, Any]:
    src = case["source"]()
    fields = {k: v for k, v in case.items() if k != "source"}
    return RunConfig(source=src if isinstance(src, str) else "", **fields), (None if isinstance(src, str) else src)


def compiled(case: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """The pipeline's output (all chunks) and the profile's limit report."""
    cfg, src = _config(case)
    sim = Simulation(cfg, src)
    try:
        chunks = list(sim.chunks())
    finally:
        sim.source.close()
    return concat_chunks(chunks), sim.profile.report()  # type: ignore[attr-defined]


def reference(case: dict[str, Any], chain: str) -> Any:
    """The reference loop over the same stream: one segment, one piece; the start state and the
    commands from the profile (its vectorised part), the IMU grid as the pipeline lays it."""
    cfg, src = _config(case)
    sim = Simulation(cfg, src)
    prof: Any = sim.profile
    piece = next(next(sim.source.segments()).pieces)
    dt = sim.dt_s
    t_a = piece.t_start_s
    n = int(math.floor((piece.t_end_s - t_a) / dt + 1e-6))
    t_end = t_a + np.arange(1, n + 1) * dt
    prof.angles(np.array([0.0]), piece.state(np.array([t_a])), piece)
    s = prof.state
    cmd, _, _ = prof._command(piece.state(t_end), s.pan_carry, s.cmd_pan, rates=False)
    out = stabilize_loop(piece, t_end, dt, prof.params, sim.geometry, cmd.C_cmd_n, cmd.w_ff_bI, cmd.w_in_n, s,
                         sim.model, initial_carry(sim.model), chain=chain)
    sim.source.close()
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_compiled_loop_equals_the_per_sample_reference_bitwise(name: str) -> None:
    case = CASES[name]
    c, report = compiled(case)
    ref = reference(case, "core")
    assert len(c) == len(ref.f)
    pairs = {"f": c.true.f_ibI_bI, "w": c.true.omega_ibI_bI, "dv": c.true.dv_ibI_bI, "dth": c.true.dtheta_ibI_bI,
             "f_m": c.meas.f_ibI_bI, "w_m": c.meas.omega_ibI_bI, "dv_m": c.meas.dv_ibI_bI,
             "dth_m": c.meas.dtheta_ibI_bI, "theta": c.gimbal_rad, "theta_dot": c.extra["gimbal_rate_rps"]}
    for key, got in pairs.items():
        assert np.array_equal(got, getattr(ref, key)), f"{key}: max diff {np.abs(got - getattr(ref, key)).max():.3e}"
    # the limit counts of the run are the reference's per-sample flags, counted
    assert report["samples"] == len(c)
    for bit, limit in enumerate(LIMITS):
        assert report[limit] == np.count_nonzero(ref.flags & (1 << bit), axis=0).tolist(), limit
    if case.get("gimbal_options") is HARD:
        for limit in LIMITS:  # the case is built to reach every limit, so each count is exercised
            assert sum(report[limit]) > 0, limit


def test_compiled_loop_matches_the_reference_chain_to_rounding() -> None:
    # the reference's own chain (numpy 3-vectors: other rounding) on a rocking turn, realistic
    # servos without friction (stiction's 1e-9 rad/s threshold and the travel limits are
    # branches a rounding difference could flip), error-free IMU
    case = dict(source=lambda: Rocking(3.0), gimbal="stabilize", imu="none",
                gimbal_options={**REAL, "coulomb_rps2": 0.0, "angle_min_deg": -1e9, "angle_max_deg": 1e9})
    c, _ = compiled(case)
    ref = reference(case, "reference")
    # the two chains round differently (numpy's BLAS products vs the kernel's scalar sums): a
    # few ulp per node, measured 5e-16 of |f| (≈ 10 m/s²), 1e-16 rad/s on ω and 3e-17 rad on the
    # angles after 3 s. The loop (ζ = 0.7, stable) carries such a difference without growth, so
    # bounds 100-1000 times the measured ones catch a real discrepancy (the smallest physical
    # effect in the loop, the 1e-9 rad/s stiction threshold, is 10^4 above them)
    assert np.abs(c.true.f_ibI_bI - ref.f).max() < 1e-13 * np.abs(ref.f).max()
    assert np.abs(c.true.omega_ibI_bI - ref.w).max() < 1e-13
    assert np.abs(c.gimbal_rad - ref.theta).max() < 1e-14
