"""Run a campaign: every combination of a plan's axes as a run on Dask, one table of results.

``agisim-replay campaign PLAN.toml --out DIR [--resume] [--scheduler ADDR | --workers N]``
expands the plan (docs/campaigns.md), runs each combination through the single-run pipeline
on an embedded local Dask cluster (one worker process per core) or an existing one, records
every finished run in ``DIR/journal.jsonl`` as it finishes and writes ``DIR/results.parquet``
and ``.csv`` (one row per run), ``DIR/summary.*`` and ``DIR/index.html``. Exit status: 0 when
every run is ok, 1 when some failed (their rows name the error), 130 on Ctrl-C (the finished
runs are kept; ``--resume`` does the rest).
"""

from __future__ import annotations

import argparse
import sys

from ..campaign import load_plan, run_campaign
from ..campaign.engine import add_engine_arguments, engine_options


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("plan", metavar="PLAN.toml", help="the campaign plan: [base], [matrix], [run]")
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="campaign folder (created; results, journal, runs)")
    p.add_argument("--resume", action="store_true", help="continue the campaign in DIR: run only what its journal lacks")
    p.add_argument("--retry-failed", action="store_true", help="with --resume, run the failed runs again too")
    p.add_argument("--overwrite", action="store_true", help="delete the campaign in DIR and start again")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress or notes")
    add_engine_arguments(p)


def run(args: argparse.Namespace) -> int:
    plan = load_plan(args.plan)
    res = run_campaign(plan, args.out, engine_options(args), resume=args.resume, retry_failed=args.retry_failed,
                       overwrite=args.overwrite, quiet=args.quiet)
    if res.interrupted:
        missing = res.total - len(res.rows)
        print(f"agisim-replay: campaign interrupted: {len(res.rows)} of {res.total} runs recorded, {missing} missing; "
              f"tables written in {args.out}; continue with --resume", file=sys.stderr)
        raise KeyboardInterrupt
    if not args.quiet:
        print(f"agisim-replay: {res.total} runs ({res.executed} run now, {res.skipped} recorded before): "
              f"{res.total - res.failed} ok, {res.failed} failed -> {args.out}/results.parquet", file=sys.stderr)
    if res.failed:
        first = next(r for r in res.rows if r["status"] != "ok")
        print(f"agisim-replay: error: {res.failed} run(s) failed, e.g. run {first['run']}: {first['error']}",
              file=sys.stderr)
        return 1
    return 0
