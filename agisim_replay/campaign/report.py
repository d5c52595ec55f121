"""The campaign report: ``DIR/index.html`` with the distribution of the headline metrics per axis
(box plots over each axis's values, PNG in ``DIR/report/``), the summary of those metrics
and the failed runs. Every metric is in ``summary.csv``; the page shows the headline ones.
"""

from __future__ import annotations

import html
import math
import os
import shutil
from pathlib import Path
from typing import Any

from ..errors import SinkError
from ..validation.report import _figure, _page, _plt, _table_html
from .results import _numeric

#: headline metrics per group (suffixes): error SDs, white noise, RMSE, air correlation
HEADLINE = (("stats.", ("_err_x_sd", "_err_y_sd", "_err_z_sd")), ("allan.", ("_white",)),
            ("validate.", ("_rad", "_m", "_mps")), ("compare.", ("_air_x_corr", "_air_y_corr", "_air_z_corr")))
MAX_PLOTS = 16


def headline_metrics(metrics: list[str]) -> list[str]:
    out = [m for prefix, ends in HEADLINE for m in metrics
           if m.startswith(prefix) and m.endswith(ends) and ".event." not in m]
    return (out or metrics)[:MAX_PLOTS]


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def plot_axis(path: Path, rows: list[dict[str, Any]], axis: str, values: list[Any], metrics: list[str]) -> None:
    """One panel per metric: a box of the ok runs for each value of ``axis``."""
    plt = _plt()
    n = len(metrics)
    ncol = min(4, n)
    nrow = math.ceil(n / ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.9 * nrow), squeeze=False)
    for ax, m in zip(axs.ravel(), metrics, strict=False):
        data = [_numeric([r.get(m) for r in rows if r.get(axis) == v]) for v in values]
        ax.boxplot([d if len(d) else [math.nan] for d in data], showmeans=True)
        ax.set_xticks(range(1, len(values) + 1), [_short(str(v)) for v in values], rotation=30, ha="right", fontsize=7)
        ax.set_title(m, fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axs.ravel()[n:]:
        ax.set_visible(False)
    fig.suptitle(f"distribution over {axis}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _short(v: str, n: int = 28) -> str:
    v = os.path.basename(v) if "/" in v and ":" not in v.split("/")[0] else v
    return v if len(v) <= n else v[: n - 1] + "…"


def write_report(folder: Path, *, title: str, facts: list[tuple[str, str]], rows: list[dict[str, Any]],
                 axes: dict[str, list[Any]], metrics: list[str], summary: list[dict[str, Any]]) -> Path:
    """Write ``folder/report/*.png`` and ``folder/index.html`` (both replaced atomically)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    head = headline_metrics([m for m in metrics if len(_numeric([r.get(m) for r in ok]))])
    figdir = folder / "report"
    tmp = folder / "report.partial"
    page = folder / "index.html"
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        figs = []
        for axis, values in axes.items():
            if len(values) < 2 or not head or not ok:
                continue
            name = f"axis_{len(figs):02d}.png"
            plot_axis(tmp / name, ok, axis, values, head)
            figs.append(_figure(f"report/{name}", f"headline metrics per value of {axis} (box: quartiles, "
                                                 "whiskers 1.5 IQR, triangle: mean)"))
        body = ["<h2>Campaign</h2>", _table_html(["", ""], [[k, v] for k, v in facts])]
        if figs:
            body += ["<h2>Distributions per axis</h2>", *figs]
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
        body.append("<p>One row per run: <a href=\"results.csv\">results.csv</a>, "
                    "<a href=\"results.parquet\">results.parquet</a>.</p>")
        page_tmp = page.with_name(page.name + ".partial")
        page_tmp.write_text(_page(html.unescape(title), "\n".join(body)), encoding="utf-8")
        shutil.rmtree(figdir, ignore_errors=True)
        tmp.rename(figdir)
        os.replace(page_tmp, page)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise SinkError(f"cannot write the report in {folder}: {err.strerror or err}") from err
    return page
