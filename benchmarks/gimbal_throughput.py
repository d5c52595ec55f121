"""Gimbal-profile throughput: one hour of synthetic:turn at 200 Hz (720 000 samples) with the
``point`` and ``stabilize`` gimbals, paper-table2 errors, to null:. Prints samples/s (wall and
CPU) and peak RSS of each case. Targets (issue 18): ``stabilize`` >= 200 000 samples/s on one
core, < 1 GB; ``point`` no slower than before the stabilise loop was compiled.

Cases (each in its own process, so that each peak RSS is its own):

* ``point``      ``point:32.0,52.04,0`` (a target 3.8 km east of the turn's centre)
* ``stabilize``  ``stabilize`` with its defaults (NED hold, ideal servos)
* ``servos``     ``stabilize`` with the realistic servos of docs/gimbal-control.md (torque lag,
                 torque, rate and travel limits, viscous and Coulomb friction)

A 1 s run first loads (on a fresh install: compiles) the numba kernels; that one-off time is
printed apart from the throughput.

Usage: python benchmarks/gimbal_throughput.py [--duration S] [--rate HZ] [--case NAME ...]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from typing import Any

from agisim_replay.pipeline import RunConfig, run

#: the realistic servos of docs/gimbal-control.md
SERVOS: dict[str, Any] = dict(
    bandwidth_hz=5.0, damping=0.7, servo_bw_hz=30.0, accel_max_rps2=100.0, rate_max_rps=3.0, viscous_per_s=1.0,
    coulomb_rps2=0.5, angle_min_deg=[-1e9, -120, -60], angle_max_deg=[1e9, 30, 60])
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "point": ("point:32.0,52.04,0", {}),
    "stabilize": ("stabilize", {}),
    "servos": ("stabilize", SERVOS),
}


def one_case(name: str, duration: float, rate: float) -> None:
    gimbal, opts = CASES[name]

    def config(seconds: float) -> RunConfig:
        return RunConfig(source=f"synthetic:turn?duration={seconds:g}", outputs=["null:"], imu_rate_hz=rate,
                         gimbal=gimbal, gimbal_options=dict(opts), imu="paper-table2", quiet=True)

    w0 = time.perf_counter()
    run(config(1.0))
    first = time.perf_counter() - w0
    w0, c0 = time.perf_counter(), time.process_time()
    summary = run(config(duration))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    n = summary["samples"]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{name:9s} {n:>9,d} samples  {n / wall:>10,.0f} samples/s wall  {n / cpu:>10,.0f} samples/s CPU  "
          f"peak RSS {peak_mb:,.0f} MB  (first call {first:.2f} s)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--case", action="append", choices=sorted(CASES), help="run only these cases (repeatable)")
    ap.add_argument("--in-process", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    cases = args.case or list(CASES)
    if args.in_process:
        for name in cases:
            one_case(name, args.duration, args.rate)
        return
    print(f"synthetic:turn, {args.duration:g} s at {args.rate:g} Hz, paper-table2 errors, to null:")
    for name in cases:
        subprocess.run([sys.executable, __file__, "--in-process", "--case", name, "--duration", str(args.duration),
                        "--rate", str(args.rate)], check=True)


if __name__ == "__main__":
    main()
