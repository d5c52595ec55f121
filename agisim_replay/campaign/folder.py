"""A campaign in its folder: plan -> runs on the engine -> journal -> tables and report.

``DIR/campaign.json`` (the plan as expanded, the version), ``DIR/journal.jsonl`` (one line
per finished run, appended as it finishes), ``DIR/results.{parquet,csv}``,
``DIR/summary.{parquet,csv}``, ``DIR/index.html`` + ``DIR/report/``, and the kept outputs in
``DIR/runs/<key>/``.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import __version__
from ..adapters.sinks._files import AtomicFile
from ..errors import SinkError, UsageError
from .engine import CampaignProgress, EngineOptions, dask_client, run_specs, stderr_log
from .journal import JOURNAL, JournalWriter, read_journal
from .plan import Plan, RunSpec, check_runs
from .report import write_report
from .results import (
    arrow_table,
    axis_value,
    column_order,
    metric_columns,
    summary_rows,
    summary_table,
    table_row,
    write_tables,
)

MANIFEST = "campaign.json"


@dataclass
class CampaignResult:
    """What a campaign call did: every run's row (plan order, finished ones only), how many
    ran in this call, whether it was interrupted."""

    rows: list[dict[str, Any]]
    executed: int
    skipped: int
    total: int
    interrupted: bool

    @property
    def failed(self) -> int:
        return sum(r["status"] != "ok" for r in self.rows)


def prepare_folder(out: Path, *, resume: bool, overwrite: bool) -> dict[str, dict[str, Any]]:
    """Create or reopen the campaign folder; returns the journal's rows (empty when new)."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    is_campaign = (out / MANIFEST).exists() or (out / JOURNAL).exists()
    if out.exists() and any(out.iterdir()):
        if not is_campaign:
            raise UsageError(f"--out {out} exists and is not a campaign folder (choose a new or empty one)")
        if overwrite:
            shutil.rmtree(out)
        elif not resume:
            raise UsageError(f"{out} holds a campaign: --resume continues it, --overwrite starts it again")
    elif resume:
        raise UsageError(f"nothing to resume in {out} (no campaign there)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SinkError(f"cannot create the campaign folder {out}: {err.strerror or err}") from err
    return read_journal(out)


def write_manifest(out: Path, plan: Plan) -> None:
    data = {"version": __version__, "plan": plan.path, "runs": len(plan.runs), "axes": plan.axes,
            "outputs": [o.lstrip(".") for o in plan.outputs], "metrics": plan.metrics, "base": plan.base}
    f = AtomicFile(out / MANIFEST, overwrite=True)
    f.prepare().write_text(json.dumps(data, indent=2, default=str) + "\n", encoding="utf-8")
    f.commit()


def run_campaign(plan: Plan, out: str | os.PathLike[str], engine: EngineOptions, *, resume: bool = False,
                 retry_failed: bool = False, overwrite: bool = False, quiet: bool = False) -> CampaignResult:
    """Run ``plan`` into the folder ``out`` (see the module docstring). Ctrl-C stops it with
    the finished runs recorded and the tables written (``interrupted`` set)."""
    check_runs(plan)
    folder = Path(out).resolve()
    journal = prepare_folder(folder, resume=resume, overwrite=overwrite)
    write_manifest(folder, plan)
    done = {k: r for k, r in journal.items() if r.get("status") == "ok" or not retry_failed}
    todo = [r for r in plan.runs if r.key not in done]
    say = (lambda _m: None) if quiet else stderr_log
    if resume:
        say(f"resume: {len(plan.runs) - len(todo)} of {len(plan.runs)} runs recorded; running {len(todo)}")
    progress = CampaignProgress(len(plan.runs), len(plan.runs) - len(todo), None if quiet else sys.stderr)
    finished: dict[str, dict[str, Any]] = {}
    complete = True
    if todo:
        with JournalWriter(folder) as jw, dask_client(engine, say) as client:

            def record(spec: RunSpec, result: dict[str, Any]) -> None:
                row = table_row(spec.index, spec.key, spec.axes, result)
                jw.append(row)
                finished[spec.key] = row

            complete = run_specs(client, todo, out_dir=str(folder), on_row=record, progress=progress,
                                 retries=None if engine.scheduler else engine.retries)
        # the tables hold what the journal holds: a Ctrl-C between the journal's line and
        # ``finished`` (a fast run finishing as the signal lands) must not leave a run out
        todo_keys = {r.key for r in todo}
        finished.update({k: r for k, r in read_journal(folder).items()
                         if k in todo_keys and k not in finished and journal.get(k) != r})  # recorded in this session
    rows = [finished.get(r.key) or done[r.key] for r in plan.runs if r.key in finished or r.key in done]
    write_results(folder, plan, rows)
    return CampaignResult(rows, len(finished), len(plan.runs) - len(todo), len(plan.runs), not complete)


def write_results(folder: Path, plan: Plan, rows: list[dict[str, Any]]) -> None:
    """results.{parquet,csv}, summary.{parquet,csv} and the report, from the finished rows."""
    axes = list(plan.axes)
    cols = column_order(rows, axes)
    write_tables(folder, "results", arrow_table(rows, cols))
    metrics = metric_columns(cols)
    srows = summary_rows(rows, {a: plan.axes[a] for a in axes}, metrics)
    write_tables(folder, "summary", summary_table(srows))
    n_ok = sum(r["status"] == "ok" for r in rows)
    facts = [("plan", plan.path), ("agisim-replay", __version__),
             ("runs", f"{len(plan.runs)} planned, {len(rows)} finished: {n_ok} ok, {len(rows) - n_ok} failed"),
             ("metrics", ", ".join(plan.metrics) or "none"),
             ("outputs kept", ", ".join(o.lstrip(".") for o in plan.outputs) or "none")]
    facts += [(f"axis {a}", ", ".join(map(str, v))) for a, v in plan.axes.items()]
    write_report(folder, title=f"agisim-replay campaign — {Path(plan.path).name}", facts=facts, rows=rows,
                 axes={a: [axis_value(v) for v in plan.axes[a]] for a in axes},
                 metrics=metrics, summary=srows)
