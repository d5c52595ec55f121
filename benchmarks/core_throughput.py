"""Core throughput: one hour of synthetic:turn at 200 Hz (720 000 samples), sine gimbal,
paper-table2 errors, to null:, in both kinematics modes. Prints samples/s (wall and CPU) and
peak RSS. Targets (issue 2): paper >= 1 000 000 samples/s, exact >= 500 000 samples/s on one
core, peak memory < 1 GB whatever the duration.

The core's kernels are compiled by numba on first use and cached on disk; a 1 s run of each
mode first loads (or, on a fresh install, compiles) them, and that one-off time is printed
separately from the throughput.

Usage: python benchmarks/core_throughput.py [--duration S] [--rate HZ] [--chunk S]
"""

from __future__ import annotations

import argparse
import resource
import time

from agisim_replay.pipeline import RunConfig, run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--chunk", type=float, default=RunConfig.chunk_s)
    args = ap.parse_args()
    for mode in ("paper", "exact"):
        w0 = time.perf_counter()
        run(RunConfig(source="synthetic:turn?duration=1", outputs=["null:"], imu_rate_hz=args.rate,
                      kinematics=mode, gimbal="sine", imu="paper-table2", quiet=True))
        print(f"{mode:6s} first call {time.perf_counter() - w0:.2f} s (loads the compiled kernels; compiles them on a fresh install)")
        cfg = RunConfig(source=f"synthetic:turn?duration={args.duration:g}", outputs=["null:"],
                        imu_rate_hz=args.rate, kinematics=mode, gimbal="sine", imu="paper-table2",
                        chunk_s=args.chunk, quiet=True)
        w0, c0 = time.perf_counter(), time.process_time()
        summary = run(cfg)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        n = summary["samples"]
        print(f"{mode:6s} {n:>9,d} samples  {n / wall:>12,.0f} samples/s wall  {n / cpu:>12,.0f} samples/s CPU")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak_mb:,.0f} MB")


if __name__ == "__main__":
    main()
