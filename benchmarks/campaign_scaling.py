"""Campaign scaling: 40 runs of a 60 s flight on 1 and on 2 Dask worker processes.

    python benchmarks/campaign_scaling.py [--runs 40] [--source SPEC] [--rate HZ]

* plain: the same run, one at a time in this process (``pipeline.run`` to ``null:``, warmed
  up), the reference time of one run;
* campaign: ``run_campaign`` of ``--runs`` seeds of that run (journal, tables and report
  included) on an embedded-style LocalCluster of 1 and of 2 single-threaded worker processes,
  each warmed up by a first campaign of one run per worker (worker start-up and the first
  run's imports are reported separately, they are paid once per campaign).

Prints the per-run time of each, samples/s, ``speed-up 2 vs 1 worker`` (target >= 1.7 on a
2-core machine) and ``overhead per run`` = campaign per-run time on 1 worker / plain run - 1
(target <= 5 %), and the peak resident memory of this process and of the workers. The
flight (default the analytic climbing turn, 60 s at 400 Hz, paper gimbal and Table 2 IMU) is
a synthetic one so that both sides do the same work: a log source would be parsed once per
worker by the campaign (its source cache) and once per plain run.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def peak_mb(who: int = resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0


def _cpu_s() -> float:
    """CPU seconds (user + system) this process has used (run on each worker)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--source", default="synthetic:turn?duration=60")
    ap.add_argument("--rate", type=float, default=400.0)
    args = ap.parse_args()

    import dask
    from distributed import LocalCluster

    from agisim_replay.campaign import EngineOptions, plan_from_dict, run_campaign
    from agisim_replay.campaign.engine import WORKER_CONFIG
    from agisim_replay.cli import run_config
    from agisim_replay.pipeline import run

    base = {"source": args.source, "imu_rate_hz": args.rate}
    cfg_dict = {**base, "outputs": ["null:"], "quiet": True}
    times, cpu = [], []
    samples = 0
    for seed in range(8):
        t, c = time.perf_counter(), time.process_time()
        samples = run(run_config({**cfg_dict, "seed": seed}))["samples"]
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    plain = statistics.median(times[1:])  # the first one loads the compiled kernels
    plain_cpu = statistics.median(cpu[1:])
    print(f"plain run: {plain:.3f} s wall, {plain_cpu:.3f} s CPU ({samples} samples, {samples / plain:,.0f} samples/s), "
          f"first {times[0]:.2f} s")

    def plan(n: int) -> object:
        return plan_from_dict({"base": base, "matrix": {"seed": list(range(n))}, "run": {"metrics": []}})

    per_run: dict[int, float] = {}
    per_run_cpu: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            t = time.perf_counter()
            with dask.config.set({**WORKER_CONFIG, "distributed.scheduler.allowed-failures": 2}):
                lc = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  scheduler_port=0, dashboard_address=None, worker_dashboard_address=None,
                                  silence_logs=logging.ERROR)
            t_start = time.perf_counter() - t
            try:
                eng = EngineOptions(scheduler=lc.scheduler_address)
                t = time.perf_counter()
                run_campaign(plan(workers), Path(tmp) / f"warm{workers}", eng, quiet=True)  # type: ignore[arg-type]
                t_warm = time.perf_counter() - t
                from distributed import Client

                with Client(lc) as client:
                    c0 = sum(client.run(_cpu_s).values())
                    t = time.perf_counter()
                    res = run_campaign(plan(args.runs), Path(tmp) / f"c{workers}", eng, quiet=True)  # type: ignore[arg-type]
                    wall = time.perf_counter() - t
                    per_run_cpu[workers] = (sum(client.run(_cpu_s).values()) - c0) / args.runs
            finally:
                lc.close()
            assert res.failed == 0 and res.executed == args.runs, res.rows[:1]
            per_run[workers] = wall / args.runs
            task_s = statistics.median(r["wall_s"] for r in res.rows)
            print(f"{workers} worker{'s' if workers > 1 else ''}: {args.runs} runs in {wall:.2f} s = "
                  f"{per_run[workers]:.3f} s per run ({args.runs * samples / wall:,.0f} samples/s; median run on "
                  f"its worker {task_s:.3f} s; worker CPU {per_run_cpu[workers]:.3f} s per run); cluster start {t_start:.1f} s, "
                  f"warm-up {t_warm:.1f} s")
    speedup = per_run[1] / per_run[2]
    overhead = per_run[1] / plain - 1.0
    print(f"speed-up 2 vs 1 worker: {speedup:.2f}x (target >= 1.7)")
    print(f"overhead per run (1 worker vs plain): {100 * overhead:+.1f} % wall, "
          f"{100 * (per_run_cpu[1] / plain_cpu - 1.0):+.1f} % CPU time (target <= 5 %)")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (a shared machine inflates the wall times)")
    print(f"peak memory: this process {peak_mb():.0f} MB, largest worker {peak_mb(resource.RUSAGE_CHILDREN):.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
