"""Vibration and front-end throughput: exact mode at 200 Hz output with a vibration model of
motor lines and a broadband floor to 500 Hz (built below: 1 m/s² RMS and two blade-pass lines, an
envelope by flight phase), through
the ICM-42688-P front end (ODR 1 kHz, 2nd-order UI filter at 250 Hz, PX4-style integration), on
one hour of ``synthetic:turn`` with the sine gimbal and Table 2 errors, to ``null:``. Prints
samples/s (wall and CPU) for the plain run and with the stages, and the peak RSS. Target
(issue 19): >= 500 000 samples/s with vibration and front end.

Usage: python benchmarks/sensing_throughput.py [--duration S] [--rate HZ]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from agisim_replay.core.vibration import Envelope, Line, SensorVibration, VibrationModel
from agisim_replay.pipeline import RunConfig, run

#: an envelope as a fit leaves it (random log-amplitude, and by flight phase: level and spread
#: differ between hover and moving flight, so the run computes the phase from the platform)
ENVELOPE = Envelope(sigma=0.2, tau_s=1.0, gamma=0.1, sigma_moving=0.3, moving_share=0.5)


def quad_model() -> VibrationModel:
    """A broadband floor to 500 Hz and two motor lines per sensor (blade pass 140 Hz, 2x 280 Hz),
    the envelope by flight phase (ENVELOPE)."""
    f = np.linspace(0.0, 500.0, 501)
    acc = np.full((len(f), 3), 2e-3)  # (m/s²)²/Hz: 1 m/s² RMS over 500 Hz
    gyr = np.full((len(f), 3), 2e-6)  # (rad/s)²/Hz
    lines_a = (Line(140.0, [1.5, 1.5, 3.0], 4.0), Line(280.0, [0.8, 0.8, 1.5], 6.0))
    lines_g = (Line(140.0, [0.02, 0.02, 0.01], 4.0), Line(280.0, [0.01, 0.01, 0.005], 6.0))
    return VibrationModel(SensorVibration(f, acc, lines_a, ENVELOPE), SensorVibration(f, gyr, lines_g, ENVELOPE),
                          "benchmark quad")


def timed(cfg: RunConfig) -> tuple[int, float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    n = run(cfg)["samples"]
    return n, time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=200.0)
    args = ap.parse_args()
    model = quad_model().to_dict()
    stages = {"plain": {}, "vibration": {"vibration": model},
              "vibration+front end": {"vibration": model, "front_end": "icm-42688-p"}}
    for name, extra in stages.items():
        warm = RunConfig(source="synthetic:turn?duration=1", outputs=["null:"], imu_rate_hz=args.rate, quiet=True, **extra)
        w0 = time.perf_counter()
        run(warm)
        first = time.perf_counter() - w0
        cfg = RunConfig(source=f"synthetic:turn?duration={args.duration:g}", outputs=["null:"], imu_rate_hz=args.rate,
                        kinematics="exact", gimbal="sine", imu="paper-table2", quiet=True, **extra)
        n, wall, cpu = timed(cfg)
        print(f"{name:20s} {n:>9,d} samples  {n / wall:>12,.0f} samples/s wall  {n / cpu:>12,.0f} samples/s CPU"
              f"  (first call {first:.2f} s)")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak_mb:,.0f} MB")


if __name__ == "__main__":
    main()
