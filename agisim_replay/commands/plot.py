"""Plot a run's output: simulated vs true IMU signals with residuals, gimbal, trajectory.

``agisim-replay plot OUTPUT [--out FILE.png|FILE.html] [--overwrite]`` for a CSV, NPZ or MCAP
output. Panels (b_I FRD, SI units): specific force simulated and true, its residual
(simulated − true); the same for the angular rate; gimbal angles with the commanded ones and
the pointing error where the run has them; the platform track (top view, local north/east from
its first point) and its height. ``--out`` defaults to OUTPUT with ``.png``; ``.html`` writes
one page with the picture inside and the ``info`` summary.
"""

from __future__ import annotations

import argparse
import base64
import html
import io
import os
from typing import Any

import numpy as np

from ..errors import SinkError, UsageError
from .run_output import RunData, load_run

EXAMPLE = "agisim-replay plot demo.csv --out demo.png"
COLORS = ("tab:red", "tab:green", "tab:blue")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("output", metavar="OUTPUT", help="a run's output: .csv, .npz or .mcap")
    parser.add_argument("--out", metavar="FILE", help="picture to write: .png or .html (default: OUTPUT.png)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing picture")
    parser.add_argument("--max-points", type=int, default=20000, metavar="N",
                        help="thin each line to at most N points (default 20000)")


def _thin(n: int, max_points: int) -> slice:
    return slice(None, None, max(1, int(np.ceil(n / max_points))))


def _residual(run: RunData, meas: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, simulated − true) on the truth's instants (MCAP's truth is a subset of the IMU's)."""
    i = np.clip(np.searchsorted(run.t_s, run.t_true_s - 1e-9), 0, len(run.t_s) - 1)
    return run.t_true_s, meas[i] - true


def figure(run: RunData, max_points: int = 20000) -> Any:
    """The matplotlib figure of ``run`` (Agg backend)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    extra_rows = (run.gimbal_rad is not None) + (run.pointing_error_rad is not None)
    rows = 4 + extra_rows
    fig = plt.figure(figsize=(15, 2.3 * rows + 0.8))
    gs = fig.add_gridspec(rows, 3)
    left = [fig.add_subplot(gs[0, :2])]
    left += [fig.add_subplot(gs[r, :2], sharex=left[0]) for r in range(1, rows)]
    sel = _thin(len(run.t_s), max_points)
    selt = _thin(len(run.t_true_s), max_points)
    for k, (meas, true, name, unit) in enumerate(((run.f, run.true_f, "f_ibI_bI", "m/s²"),
                                                 (run.w, run.true_w, "ω_ibI_bI", "rad/s"))):
        ax, axr = left[2 * k], left[2 * k + 1]
        tr, res = _residual(run, meas, true)
        for j, a in enumerate("xyz"):
            ax.plot(run.t_s[sel], meas[sel, j], color=COLORS[j], lw=0.6, label=f"{a} simulated")
            ax.plot(run.t_true_s[selt], true[selt, j], color="k", lw=0.6, ls=(0, (4, 3)),
                    label="true" if j == 0 else None)
            axr.plot(tr[selt], res[selt, j], color=COLORS[j], lw=0.5, label=a)
        sd = np.nanstd(res, axis=0)
        ax.set_ylabel(f"{name} [{unit}]")
        axr.set_ylabel(f"residual [{unit}]")
        axr.axhline(0.0, color="0.4", lw=0.6)
        axr.set_title(f"simulated − true: SD x/y/z {sd[0]:.3g} / {sd[1]:.3g} / {sd[2]:.3g} {unit}",
                      fontsize=8, loc="left")
        ax.legend(fontsize=7, ncol=4, loc="upper right")
        axr.legend(fontsize=7, ncol=3, loc="upper right")
    r = 4
    if run.gimbal_rad is not None:
        ax = left[r]
        tg = run.t_gimbal_s if run.t_gimbal_s is not None else run.t_s
        sg = _thin(len(tg), max_points)
        for j, a in enumerate(("pan", "tilt", "roll")):
            ax.plot(tg[sg], np.degrees(run.gimbal_rad[sg, j]), color=COLORS[j], lw=0.8, label=a)
            if run.gimbal_cmd_rad is not None:
                ax.plot(tg[sg], np.degrees(run.gimbal_cmd_rad[sg, j]), color=COLORS[j], lw=0.8, ls=":",
                        label=f"{a} commanded")
        ax.set_ylabel("gimbal [deg]")
        ax.legend(fontsize=7, ncol=6, loc="upper right")
        r += 1
    if run.pointing_error_rad is not None:
        ax = left[r]
        pe = np.asarray(run.pointing_error_rad, float)
        ax.semilogy(run.t_s[sel], np.maximum(pe[sel], 1e-16), color="k", lw=0.7)
        ax.set_ylabel("pointing error [rad]")
        ax.set_title(f"RMS {np.sqrt(np.nanmean(pe**2)):.3g} rad, max {np.nanmax(pe):.3g} rad",
                     fontsize=8, loc="left")
    for ax in left:
        ax.grid(alpha=0.3)
    left[-1].set_xlabel("t [s]")
    top = fig.add_subplot(gs[: rows // 2 + rows % 2, 2])
    sp = _thin(len(run.t_pose_s), max_points)
    top.plot(run.east_m[sp], run.north_m[sp], color="tab:blue", lw=1.0)
    top.plot(run.east_m[:1], run.north_m[:1], "o", color="tab:green", ms=5, label="start")
    top.plot(run.east_m[-1:], run.north_m[-1:], "s", color="tab:red", ms=5, label="end")
    top.set_xlabel("east [m]")
    top.set_ylabel("north [m]")
    top.set_title("platform track (top view)", fontsize=9)
    top.set_aspect("equal", adjustable="datalim")
    top.legend(fontsize=7)
    top.grid(alpha=0.3)
    hax = fig.add_subplot(gs[rows // 2 + rows % 2:, 2])
    hax.plot(run.t_pose_s[sp], run.up_m[sp], color="tab:blue", lw=1.0)
    hax.set_xlabel("t [s]")
    hax.set_ylabel("height above start [m]")
    hax.grid(alpha=0.3)
    fig.suptitle(f"{os.path.basename(run.path)} — {len(run.t_s):,d} samples, "
                 f"{run.t_s[-1] - run.t_s[0]:.1f} s ({run.kind.upper()}, b_I FRD)", fontsize=11)
    fig.tight_layout()
    return fig


def write_plot(run: RunData, path: str, overwrite: bool = False, max_points: int = 20000) -> None:
    """Write ``path`` (.png or .html) through ``path.partial``; never half a file."""
    import matplotlib.pyplot as plt

    low = path.lower()
    if not low.endswith((".png", ".html")):
        raise UsageError(f"plot --out needs a .png or .html file name, got {path!r}")
    if os.path.exists(path) and not overwrite:
        raise SinkError(f"{path} exists (use --overwrite to replace it)")
    fig = figure(run, max_points)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=90)
    finally:
        plt.close(fig)
    data = buf.getvalue()
    if low.endswith(".html"):
        from .info import describe, render, render_table

        d = describe(run.path)
        text = render_table(d) if "topics" not in d else render(d)
        data = (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>"
                f"{html.escape(os.path.basename(run.path))}</title></head><body style=\"font-family:sans-serif\">"
                f"<h1>{html.escape(os.path.basename(run.path))}</h1><pre>{html.escape(text)}</pre>"
                f"<img alt=\"plot of {html.escape(run.path)}\" style=\"max-width:100%\" "
                f"src=\"data:image/png;base64,{base64.b64encode(data).decode('ascii')}\">"
                "</body></html>\n").encode()
    tmp = path + ".partial"
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except OSError as err:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise SinkError(f"cannot write {path}: {err.strerror or err}") from err


def run(args: argparse.Namespace) -> int:
    out = args.out or os.path.splitext(args.output)[0] + ".png"
    if args.max_points < 10:
        raise UsageError(f"--max-points must be >= 10, got {args.max_points}")
    data = load_run(args.output)
    write_plot(data, out, overwrite=args.overwrite, max_points=args.max_points)
    print(f"wrote {out}")
    return 0
