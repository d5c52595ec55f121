"""The campaign report: ``DIR/index.html`` with the distribution of the headline metrics over all
runs and per value of each axis (inline SVG box plots: box p25–p75, whiskers p5–p95, bar the
median, dot the mean, small marks the runs), the summary of those metrics and the failed runs.
Every metric is in ``summary.csv``; the page shows the headline ones. SVG written here costs
milliseconds for thousands of runs (matplotlib took seconds per figure).
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..adapters.sinks._files import AtomicFile
from ..errors import SinkError
from ..validation.report import _page, _table_html
from .results import _numeric, describe

#: headline metrics per group (suffixes): error SDs, white noise, RMSE, air correlation
HEADLINE = (("stats.", ("_err_x_sd", "_err_y_sd", "_err_z_sd")), ("allan.", ("_white",)),
            ("validate.", ("_rad", "_m", "_mps")), ("compare.", ("_air_x_corr", "_air_y_corr", "_air_z_corr")))
MAX_PLOTS = 16
W, H, LEFT, BOTTOM, TOP = 300, 190, 58, 56, 22


def headline_metrics(metrics: list[str]) -> list[str]:
    """The metrics the page plots (at most MAX_PLOTS)."""
    out = [m for prefix, ends in HEADLINE for m in metrics
           if m.startswith(prefix) and m.endswith(ends) and ".event." not in m]
    return (out or metrics)[:MAX_PLOTS]


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _short(v: str, n: int = 22) -> str:
    v = v.rsplit("/", 1)[-1]  # a file's or URL's name
    return v if len(v) <= n else v[: n - 1] + "…"


def box_svg(title: str, groups: list[tuple[str, np.ndarray]]) -> str:
    """One panel: a box per (label, values) group, on a shared linear y axis."""
    vals = [g for _, g in groups if len(g)]
    allv = np.concatenate(vals) if vals else np.zeros(0)
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" class="box">',
             f'<text x="{W / 2}" y="14" text-anchor="middle" font-size="11">{html.escape(title)}</text>']
    if not len(allv):
        parts.append(f'<text x="{W / 2}" y="{H / 2}" text-anchor="middle" font-size="10">no values</text></svg>')
        return "".join(parts)
    lo, hi = float(np.min(allv)), float(np.max(allv))
    if hi - lo <= 1e-12 * max(abs(hi), 1e-300):
        lo, hi = lo - 0.5 * (abs(lo) or 1.0), hi + 0.5 * (abs(hi) or 1.0)
    pad = 0.06 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    y0, y1 = H - BOTTOM, TOP

    def y(v: float) -> float:
        return y0 + (v - lo) / (hi - lo) * (y1 - y0)

    parts.append(f'<line x1="{LEFT}" y1="{y1}" x2="{LEFT}" y2="{y0}" stroke="#888"/>')
    for v in (lo + pad, hi - pad):
        parts.append(f'<text x="{LEFT - 4}" y="{y(v) + 3:.1f}" text-anchor="end" font-size="9">{v:.4g}</text>'
                     f'<line x1="{LEFT - 2}" y1="{y(v):.1f}" x2="{W - 4}" y2="{y(v):.1f}" stroke="#eee"/>')
    step = (W - LEFT - 8) / max(len(groups), 1)
    for i, (label, g) in enumerate(groups):
        xc = LEFT + step * (i + 0.5)
        bw = min(0.6 * step, 36)
        parts.append(f'<text transform="translate({xc:.1f},{y0 + 10}) rotate(30)" font-size="9">'
                     f'{html.escape(_short(label))}</text>')
        if not len(g):
            continue
        d = describe(g)
        parts.append(f'<line x1="{xc:.1f}" y1="{y(d["p05"]):.1f}" x2="{xc:.1f}" y2="{y(d["p95"]):.1f}" stroke="#333"/>'
                     f'<rect x="{xc - bw / 2:.1f}" y="{y(d["p75"]):.1f}" width="{bw:.1f}" '
                     f'height="{max(y(d["p25"]) - y(d["p75"]), 0.5):.1f}" fill="#9ecae1" stroke="#333"/>'
                     f'<line x1="{xc - bw / 2:.1f}" y1="{y(d["p50"]):.1f}" x2="{xc + bw / 2:.1f}" '
                     f'y2="{y(d["p50"]):.1f}" stroke="#d62728" stroke-width="2"/>'
                     f'<circle cx="{xc:.1f}" cy="{y(d["mean"]):.1f}" r="2.5" fill="#2ca02c"/>')
        if len(g) <= 200:
            parts += [f'<line x1="{xc + bw / 2 + 2:.1f}" y1="{y(float(v)):.1f}" x2="{xc + bw / 2 + 6:.1f}" '
                      f'y2="{y(float(v)):.1f}" stroke="#555"/>' for v in g]
    parts.append("</svg>")
    return "".join(parts)


def write_report(folder: Path, *, title: str, facts: list[tuple[str, str]], rows: list[dict[str, Any]],
                 axes: dict[str, list[Any]], metrics: list[str], summary: list[dict[str, Any]]) -> Path:
    """Write ``folder/index.html`` (through ``index.html.partial``)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    head = headline_metrics([m for m in metrics if len(_numeric([r.get(m) for r in ok]))])
    body = ["<h2>Campaign</h2>", _table_html(["", ""], [[k, v] for k, v in facts])]
    if head and ok:
        body.append("<h2>Distributions</h2><p>Box p25–p75, whiskers p5–p95, red bar the median, green dot "
                    "the mean, ticks the runs (ok runs only).</p>")
        body.append("<h3>all runs</h3>" + "".join(
            box_svg(m, [("all", _numeric([r.get(m) for r in ok]))]) for m in head))
        for axis, values in axes.items():
            sel = [[r for r in ok if r.get(axis) == v] for v in values]
            if len(values) < 2 or max(len(s) for s in sel) < 2:
                continue  # one run per value (e.g. seeds): its distribution is the "all runs" one
            body.append(f"<h3>per {html.escape(axis)}</h3>" + "".join(
                box_svg(m, [(str(v), _numeric([r.get(m) for r in s])) for v, s in zip(values, sel, strict=True)])
                for m in head))
    heads = ["axis", "value", "metric", "n", "mean", "sd", "p05", "p50", "p95"]
    srows = [[str(s["axis"]), str(s["value"]), s["metric"], *(_fmt(s[k]) for k in heads[3:])]
             for s in summary if s["metric"] in head]
    if srows:
        body += ["<h2>Summary of the headline metrics (all metrics: summary.csv)</h2>", _table_html(heads, srows)]
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        body += [f"<h2>Failed runs ({len(failed)})</h2>",
                 _table_html(["run", "key", "error"], [[str(r["run"]), r["key"], r.get("error") or ""]
                                                      for r in failed[:200]])]
    body.append('<p>One row per run: <a href="results.csv">results.csv</a>, '
                '<a href="results.parquet">results.parquet</a>.</p>')
    page = AtomicFile(folder / "index.html", overwrite=True)
    try:
        page.prepare().write_text(_page(title, "\n".join(body)), encoding="utf-8")
        page.commit()
    except OSError as err:
        page.discard()
        raise SinkError(f"cannot write the report {page.path}: {err.strerror or err}") from err
    return page.path
