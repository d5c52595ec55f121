"""The campaign's tables: one row per run (Parquet and CSV) and the summary of each metric over
each axis. Files are written as ``*.partial`` and renamed when complete.

Results columns, in this order: ``run`` (index in the plan), ``key``, one column per matrix
axis (list values as JSON text), ``status`` (``ok`` / ``failed``), ``error`` (the one-line
error of a failed run, else empty), ``wall_s`` (the run's time on its worker), ``samples``,
``worker`` (host:pid), ``warnings``, ``source_sha256``, ``output_<suffix>`` (paths relative
to the campaign folder), then the metric columns ``<metric>.<name>``.

Summary columns: ``axis`` (``*`` for all runs), ``value``, ``metric``, ``n`` (ok runs with a
value), ``mean``, ``sd`` (sample SD, n − 1; null for n = 1), ``min``, ``p05``, ``p25``,
``p50``, ``p75``, ``p95``, ``max`` (linear-interpolated percentiles).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..adapters.sinks._files import AtomicFile
from ..errors import SinkError

FIXED = ("run", "key")
AFTER_AXES = ("status", "error", "wall_s", "samples", "worker", "warnings", "source_sha256")
METRIC_GROUPS = ("stats.", "allan.", "validate.", "compare.")
SUMMARY_STATS = ("n", "mean", "sd", "min", "p05", "p25", "p50", "p75", "p95", "max")


def axis_value(value: Any) -> Any:
    """An axis value as the tables hold it: scalars as they are, lists and tables as JSON text."""
    return value if isinstance(value, str | int | float | bool) else json.dumps(value)


def table_row(index: int, key: str, axes: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
    """The journal/results row of a finished run (the result of ``task.execute``)."""
    row: dict[str, Any] = {"run": index, "key": key}
    for name, value in axes.items():
        row[name] = axis_value(value)
    row.update({k: v for k, v in result.items() if not k.startswith("_")})
    return row


def column_order(rows: list[dict[str, Any]], axes: list[str]) -> list[str]:
    """Fixed columns, axes, run facts, outputs, then metrics grouped as METRIC_GROUPS."""
    seen: dict[str, None] = {}
    for r in rows:
        for k in r:
            seen.setdefault(k, None)
    cols = [*FIXED, *axes, *AFTER_AXES]
    outputs = sorted(k for k in seen if k.startswith("output_"))
    metrics = [k for g in METRIC_GROUPS for k in seen if k.startswith(g)]
    rest = [k for k in seen if k not in cols and k not in outputs and k not in metrics]
    return cols + outputs + rest + metrics


def metric_columns(columns: list[str]) -> list[str]:
    return [c for c in columns if c.startswith(METRIC_GROUPS)]


def _arrow_column(values: list[Any]) -> Any:
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if all(isinstance(v, bool) for v in present) and present:
        return pa.array(values, type=pa.bool_())
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present) and present:
        return pa.array(values, type=pa.int64())
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values],
                    type=pa.string())


def arrow_table(rows: list[dict[str, Any]], columns: list[str]) -> Any:
    import pyarrow as pa

    return pa.table({c: _arrow_column([r.get(c) for r in rows]) for c in columns})


def write_tables(folder: Path, stem: str, table: Any) -> list[Path]:
    """``stem.parquet`` and ``stem.csv`` in ``folder``, each through ``*.partial``."""
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    written = []
    for suffix, write in ((".parquet", lambda t, p: pq.write_table(t, p)),
                          (".csv", lambda t, p: pacsv.write_csv(t, p))):
        out = AtomicFile(folder / f"{stem}{suffix}", overwrite=True)
        try:
            write(table, str(out.prepare()))
            out.commit()
        except (OSError, ValueError) as err:
            out.discard()
            raise SinkError(f"cannot write {out.path}: {err}") from err
        written.append(out.path)
    return written


def _numeric(values: list[Any]) -> np.ndarray:
    out = [float(v) for v in values if isinstance(v, int | float) and not isinstance(v, bool)
           and v is not None and math.isfinite(float(v))]
    return np.asarray(out, dtype=float)


def describe(values: np.ndarray) -> dict[str, Any]:
    """n, mean, SD (n − 1), min, percentiles and max of ``values`` (None where undefined)."""
    n = len(values)
    if n == 0:
        return {"n": 0, **{k: None for k in SUMMARY_STATS[1:]}}
    p = np.percentile(values, [5, 25, 50, 75, 95])
    return {"n": n, "mean": float(np.mean(values)), "sd": float(np.std(values, ddof=1)) if n > 1 else None,
            "min": float(np.min(values)), "p05": float(p[0]), "p25": float(p[1]), "p50": float(p[2]),
            "p75": float(p[3]), "p95": float(p[4]), "max": float(np.max(values))}


def summary_rows(rows: list[dict[str, Any]], axes: dict[str, list[Any]], metrics: list[str]) -> list[dict[str, Any]]:
    """Each metric (and ``wall_s``) over all ok runs (axis ``*``) and per value of each axis."""
    ok = [r for r in rows if r.get("status") == "ok"]
    out = []
    groups: list[tuple[str, str, list[dict[str, Any]]]] = [("*", "*", ok)]
    for name, values in axes.items():
        for v in values:
            shown = axis_value(v)
            groups.append((name, str(shown), [r for r in ok if r.get(name) == shown]))
    for metric in ["wall_s", *metrics]:
        if not len(_numeric([r.get(metric) for r in ok])):
            continue  # a text column (compare.imu) or a metric no run has
        for axis, value, sel in groups:
            out.append({"axis": axis, "value": value, "metric": metric, **describe(_numeric([r.get(metric) for r in sel]))})
    return out


def summary_table(srows: list[dict[str, Any]]) -> Any:
    return arrow_table(srows, ["axis", "value", "metric", *SUMMARY_STATS])
