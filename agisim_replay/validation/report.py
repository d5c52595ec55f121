"""Report folder for ``validate`` and ``allan``: PNG plots (matplotlib, Agg) and ``index.html``.

Plots follow the paper: Fig. 5–7 (simulated IMU signals against the truth), Fig. 8 (a) 3-D and
(b) top-view trajectory with the marked instants, (c)/(d) navigation errors with the IMU on
the airframe (gimbal OFF) and on the gimbal's inner frame (gimbal ON). The folder is written
as ``DIR.partial`` and renamed on success; an existing ``DIR`` is replaced only if asked.
"""

from __future__ import annotations

import html
import json
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SinkError

if TYPE_CHECKING:
    from ..records import ImuChunk
    from . import ValidationRun

Array = np.ndarray

EVENT_LABELS = {"ascent_start": "(i) start of ascent", "cruise_start": "(ii) start of cruise",
                "turn_start": "(iii) start of turn", "turn_end": "(iv) end of turn"}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


@contextmanager
def report_dir(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Yield ``PATH.partial`` to fill; rename it to ``PATH`` on success, remove it on error."""
    final = Path(path)
    if final.exists() and not overwrite:
        raise SinkError(f"report folder {final} exists (use --overwrite to replace it)")
    tmp = final.with_name(final.name + ".partial")
    try:
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
    except OSError as err:
        raise SinkError(f"cannot create report folder {tmp}: {err.strerror or err}") from err
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    try:
        if final.exists():
            shutil.rmtree(final)
        tmp.rename(final)
    except OSError as err:
        raise SinkError(f"cannot finalise report folder {final}: {err.strerror or err}") from err


def detect_events(t_s: Array, v_n: Array, C_b_n: Array) -> dict[str, float]:
    """Marked instants from the platform truth when the source does not name them.

    ascent_start: climb rate first above 1 m/s; cruise_start: after that, first time the
    climb rate stays below 0.5 m/s for 5 s; turn_start/turn_end: first stretch where the
    heading rate exceeds 5 °/s (yaw from C_b_n). Missing instants are left out.
    """
    ev: dict[str, float] = {}
    t = np.asarray(t_s)
    climb = -np.asarray(v_n)[:, 2]
    up = np.nonzero(climb > 1.0)[0]
    if up.size:
        ev["ascent_start"] = float(t[up[0]])
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
        w = max(1, int(round(5.0 / dt)))
        calm = np.abs(climb) < 0.5
        if len(calm) > w:
            run = np.convolve(calm[up[0]:].astype(float), np.ones(w), "valid") >= w
            idx = np.nonzero(run)[0]
            if idx.size:
                ev["cruise_start"] = float(t[up[0] + idx[0]])
    yaw = np.unwrap(np.arctan2(C_b_n[:, 1, 0], C_b_n[:, 0, 0]))
    if len(t) > 2:
        rate = np.abs(np.gradient(yaw, t))
        fast = np.nonzero(rate > np.deg2rad(5.0))[0]
        if fast.size:
            ev["turn_start"] = float(t[fast[0]])
            after = np.nonzero(rate[fast[0]:] < np.deg2rad(1.0))[0]
            if after.size:
                ev["turn_end"] = float(t[fast[0] + after[0]])
    return ev


def _mark(ax: Any, events: dict[str, float]) -> None:
    for name, te in events.items():
        ax.axvline(te, color="0.5", lw=0.8, ls=":")
        ax.annotate(EVENT_LABELS.get(name, name).split(" ")[0], (te, 1.0),
                    xycoords=("data", "axes fraction"), fontsize=7, ha="center", va="bottom")


def plot_imu_signals(path: Path, chunk: Any, title: str, t_max_s: float | None = 30.0,
                     noise_sd: tuple[Array, Array] | None = None) -> None:
    """Fig. 5–7 style: (a) specific force, (b) angular rate, simulated and true per axis (the
    truth drawn thin underneath, so the simulated lines stay visible), each with its residual
    (simulated − true) below and, with ``noise_sd`` = (f SD (3,) m/s², ω SD (3,) rad/s) of the
    white noise per sample, the ±3σ band the residual's white part stays in 99.7 % of the time."""
    plt = _plt()
    t = chunk.t_s
    sel = t <= (t[0] + t_max_s) if t_max_s else np.ones(len(t), dtype=bool)
    fig, axs = plt.subplots(4, 1, figsize=(9, 10), sharex=True,
                            gridspec_kw={"height_ratios": [2, 1.2, 2, 1.2]})
    cols = ("tab:red", "tab:green", "tab:blue")
    for i, (meas, true, lab, unit) in enumerate((
        (chunk.meas.f_ibI_bI, chunk.true.f_ibI_bI, "f_ibI_bI", "m/s²"),
        (chunk.meas.omega_ibI_bI, chunk.true.omega_ibI_bI, "ω_ibI_bI", "rad/s"),
    )):
        ax, axr = axs[2 * i], axs[2 * i + 1]
        res = meas[sel] - true[sel]
        for k, ax_name in enumerate("xyz"):
            ax.plot(t[sel], true[sel, k], color="k", lw=1.6, alpha=0.35, label="truth" if k == 0 else None, zorder=1)
            ax.plot(t[sel], meas[sel, k], color=cols[k], lw=0.5, label=f"{ax_name} simulated", zorder=2)
            axr.plot(t[sel], res[:, k], color=cols[k], lw=0.4, label=ax_name)
        if noise_sd is not None:
            sd = float(np.max(noise_sd[i]))
            if sd > 0:
                axr.axhspan(-3 * sd, 3 * sd, color="0.8", alpha=0.5, lw=0, label="±3σ white noise", zorder=0)
        axr.axhline(0.0, color="0.3", lw=0.6)
        ax.set_ylabel(f"{lab} [{unit}]")
        axr.set_ylabel(f"sim − true [{unit}]")
        mean = np.mean(res, axis=0)
        axr.set_title("residual, mean x/y/z " + " / ".join(f"{m:.3g}" for m in mean) + f" {unit} (biases, "
                      "scale factors) plus noise", fontsize=8, loc="left")
        for a in (ax, axr):
            a.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
        axr.legend(fontsize=7, ncol=4, loc="upper right")
    axs[0].set_title(f"(a) specific force   (b) angular rate — {title}", fontsize=10)
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_trajectory(path: Path, lat_rad: Array, lon_rad: Array, h_m: Array, t_s: Array,
                    events: dict[str, float]) -> None:
    """Fig. 8 (a) 3-D trajectory in LLA and (b) top view, with the marked instants."""
    plt = _plt()
    lat, lon = np.rad2deg(lat_rad), np.rad2deg(lon_rad)
    fig = plt.figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(lon, lat, h_m, lw=1.2)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(lon, lat, lw=1.2)
    for name, te in events.items():
        i = int(np.clip(np.searchsorted(t_s, te), 0, len(t_s) - 1))
        lab = EVENT_LABELS.get(name, name)
        ax.scatter([lon[i]], [lat[i]], [h_m[i]], color="tab:red", s=18)
        ax.text(lon[i], lat[i], h_m[i], " " + lab.split(" ")[0], fontsize=8)
        ax2.plot(lon[i], lat[i], "o", color="tab:red", ms=4)
        ax2.annotate(lab, (lon[i], lat[i]), fontsize=7, xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("lon [°]")
    ax.set_ylabel("lat [°]")
    ax.set_zlabel("h [m]")
    ax.set_title("(a) 3-D trajectory", fontsize=10)
    ax2.set_xlabel("lon [°]")
    ax2.set_ylabel("lat [°]")
    ax2.set_title("(b) top view", fontsize=10)
    ax2.grid(alpha=0.3)
    ax2.ticklabel_format(useOffset=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def filter_sigma_ned(solution: Any, lat_rad: Array, lon_rad: Array, t_s: Array) -> dict[str, Array]:
    """Filter 1σ of heading (rad), position and velocity (NED, m and m/s) at the GNSS updates,
    from the covariance diagonal (ECEF error states, Groves' order): each NED σ is the ECEF
    diagonal rotated (σ_n² = Σ_j C_n_e[i, j]² P_jj; the off-diagonal terms are not stored)."""
    from .ins_gnss import C_n_e

    tu = np.asarray(solution.t_update_s, dtype=float)
    i = np.clip(np.searchsorted(t_s, tu), 0, len(t_s) - 1)
    C_ne = np.swapaxes(C_n_e(lat_rad[i], lon_rad[i]), -1, -2)  # e -> n
    C2 = C_ne**2
    P = np.asarray(solution.P_diag, dtype=float)
    return {"t_s": tu, "heading_rad": np.sqrt(np.einsum("kj,kj->k", C2[:, 2, :], P[:, 0:3])),
            "vel_n_mps": np.sqrt(np.einsum("kij,kj->ki", C2, P[:, 3:6])),
            "pos_n_m": np.sqrt(np.einsum("kij,kj->ki", C2, P[:, 6:9]))}


def plot_errors(path: Path, errors: Any, title: str, events: dict[str, float],
                sigma: dict[str, Array] | None = None) -> None:
    """Fig. 8 (c)/(d): heading, position and velocity errors (NED) over time, with the
    filter's own ±3σ band (``sigma`` from :func:`filter_sigma_ned`) where it is given."""
    plt = _plt()
    t = errors.t_s
    fig, axs = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    axs[0].plot(t, errors.att_n_rad[:, 2] * 1e3, color="k", lw=0.8, label="heading error")
    axs[0].set_ylabel("heading err [mrad]")
    if sigma is not None:
        s3 = 3e3 * sigma["heading_rad"]
        axs[0].fill_between(sigma["t_s"], -s3, s3, color="0.75", alpha=0.5, lw=0, step="post",
                            label="filter ±3σ")
        axs[0].legend(fontsize=7, loc="upper right")
    for ax, data, key in ((axs[1], errors.pos_n_m, "pos_n_m"), (axs[2], errors.vel_n_mps, "vel_n_mps")):
        for k, (n, c) in enumerate(zip("NED", ("tab:red", "tab:green", "tab:blue"), strict=True)):
            ax.plot(t, data[:, k], color=c, lw=0.8, label=n)
            if sigma is not None:
                ax.plot(sigma["t_s"], 3 * sigma[key][:, k], color=c, lw=0.6, ls=":", drawstyle="steps-post",
                        label=f"±3σ {n}" if k == 0 else None)
                ax.plot(sigma["t_s"], -3 * sigma[key][:, k], color=c, lw=0.6, ls=":", drawstyle="steps-post")
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    axs[1].set_ylabel("position err [m]")
    axs[2].set_ylabel("velocity err [m/s]")
    axs[2].set_xlabel("t [s]")
    for ax in axs:
        ax.grid(alpha=0.3)
        _mark(ax, events)
    axs[0].set_title(title, fontsize=10, pad=12)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_allan(path: Path, tau: Array, adev_f: Array, adev_w: Array, title: str,
               duration_s: float | None = None, preset: dict[str, tuple[float, float, float]] | None = None) -> None:
    """Log-log Allan deviation of the accelerometers (m/s²) and gyros (rad/s), per axis.

    With ``duration_s``: the 1σ confidence band of each curve, σ(1 ± 1/√(2(T/τ − 1))) (the
    relative uncertainty the read-off uses). With ``preset`` = {"accel"|"gyro": (white N,
    bias instability B, random walk K)}: the preset's reference lines N/√τ, 0.664 B and K√(τ/3).
    """
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, ad, unit, name, sensor in ((axs[0], adev_f, "m/s²", "accelerometer", "accel"),
                                       (axs[1], adev_w, "rad/s", "gyro", "gyro")):
        for k, (n, c) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"), strict=True)):
            ax.loglog(tau, ad[:, k], color=c, lw=1.0, marker=".", ms=3, label=n)
            if duration_s:
                rel = 1.0 / np.sqrt(np.maximum(2.0 * (duration_s / tau - 1.0), 1e-12))
                ax.fill_between(tau, ad[:, k] * np.maximum(1 - rel, 1e-3), ad[:, k] * (1 + rel),
                                color=c, alpha=0.12, lw=0, label="1σ confidence" if k == 0 else None)
        if preset is not None and sensor in preset:
            white, bi, rw = preset[sensor]
            if white > 0:
                ax.loglog(tau, white / np.sqrt(tau), color="k", ls="--", lw=0.8, label="preset white N/√τ")
            if bi > 0:
                ax.axhline(0.664 * bi, color="k", ls="-.", lw=0.8, label="preset 0.664·B")
            if rw > 0:
                ax.loglog(tau, rw * np.sqrt(tau / 3.0), color="k", ls=":", lw=0.8, label="preset K√(τ/3)")
        ax.set_xlabel("τ [s]")
        ax.set_ylabel(f"Allan deviation [{unit}]")
        ax.set_title(f"{name} — {title}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>"
            "body{font-family:sans-serif;max-width:1100px;margin:1em auto;padding:0 1em}"
            "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #999;"
            "padding:3px 8px;text-align:right}th{background:#eee}img{max-width:100%}"
            "pre{background:#f6f6f6;padding:.5em;overflow:auto}</style></head><body>\n"
            f"<h1>{html.escape(title)}</h1>\n{body}\n</body></html>\n")


def _table_html(headers: list[str], rows: list[list[str]]) -> str:
    h = "".join(f"<th>{html.escape(x)}</th>" for x in headers)
    r = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>\n"
                for row in rows)
    return f"<table><tr>{h}</tr>\n{r}</table>"


def _figure(src: str, caption: str) -> str:
    return (f"<figure><img src=\"{html.escape(src)}\" alt=\"{html.escape(caption)}\">"
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def write_validation_report(
    out_dir: str | os.PathLike[str], *, chunks: dict[str, ImuChunk], runs: dict[str, ValidationRun],
    table_headers: list[str], table_rows: list[list[str]], summary: dict[str, Any],
    events: dict[str, float], overwrite: bool = False, noise_sd: tuple[Array, Array] | None = None,
) -> Path:
    """Write the ``validate`` report: plots for the first seed, the Table 4 comparison.

    chunks/runs: {"gimbal_off": ImuChunk/ValidationRun, "gimbal_on": ...}; summary: the JSON
    result (embedded verbatim). Returns the final folder.
    """
    figs: list[tuple[str, str, Callable[[Path], None]]] = []
    on, off = chunks.get("gimbal_on"), chunks.get("gimbal_off")
    base = on if on is not None else off
    if base is None:
        raise ValueError("write_validation_report needs a 'gimbal_on' or 'gimbal_off' chunk")
    if on is not None:
        figs.append(("imu_signals_gimbal_on.png",
                     "Simulated IMU signals against the truth and their residuals, gimbal ON (cf. paper Fig. 7)",
                     lambda p: plot_imu_signals(p, on, "gimbal ON", noise_sd=noise_sd)))
    if off is not None:
        figs.append(("imu_signals_gimbal_off.png",
                     "Simulated IMU signals against the truth and their residuals, gimbal OFF",
                     lambda p: plot_imu_signals(p, off, "gimbal OFF", noise_sd=noise_sd)))
    figs.append(("trajectory.png", "Fig. 8 (a) 3-D trajectory and (b) top view, marked instants",
                 lambda p: plot_trajectory(p, base.platform.lat_rad, base.platform.lon_rad,
                                           base.platform.h_m, base.t_s, events)))
    for key, lab, letter in (("gimbal_off", "IMU on the airframe (gimbal OFF)", "c"),
                             ("gimbal_on", "IMU on the gimbal inner frame (gimbal ON)", "d")):
        if key in runs:
            run = runs[key]
            ch = chunks.get(key, base)
            sig = filter_sigma_ned(run.solution, ch.imu.lat_rad, ch.imu.lon_rad, ch.t_s)
            figs.append((f"errors_{key}.png", f"Fig. 8 ({letter}) navigation errors with the filter's ±3σ, {lab}",
                         partial(plot_errors, errors=run.errors, title=f"({letter}) navigation errors — {lab}",
                                 events=events, sigma=sig)))
    with report_dir(out_dir, overwrite) as tmp:
        for name, _, fn in figs:
            fn(tmp / name)
        paper = summary.get("paper_flight", True)
        body = ["<h2>Table 4 — RMSE, ours beside the paper's</h2>" if paper else
                "<h2>Navigation RMSE (Table 4 quantities; the paper's numbers are for its own flight, "
                "jsbsim:c310-paper, and are not shown for this source)</h2>",
                _table_html(table_headers, table_rows),
                "<h2>Figures</h2>"]
        body += [_figure(name, cap) for name, cap, _ in figs]
        body.append("<h2>Settings and results (JSON)</h2><pre>"
                    + html.escape(json.dumps(summary, indent=2)) + "</pre>")
        (tmp / "index.html").write_text(_page("agisim-replay validate", "\n".join(body)),
                                        encoding="utf-8")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return Path(out_dir)


def write_allan_report(
    out_dir: str | os.PathLike[str], *, tau: Array, adev_f: Array, adev_w: Array,
    table_headers: list[str], table_rows: list[list[str]], summary: dict[str, Any],
    title: str, overwrite: bool = False, preset: dict[str, tuple[float, float, float]] | None = None,
) -> Path:
    """Write the ``allan`` report: the log-log plot (confidence bands, the preset's reference
    lines) and the read-off table."""
    with report_dir(out_dir, overwrite) as tmp:
        plot_allan(tmp / "allan.png", tau, adev_f, adev_w, title, summary.get("duration_s"), preset)
        body = ["<h2>Noise figures read off the curves, beside the preset</h2>",
                _table_html(table_headers, table_rows), "<h2>Allan deviation</h2>",
                _figure("allan.png", f"Overlapping Allan deviation — {title}"),
                "<h2>Settings and results (JSON)</h2><pre>"
                + html.escape(json.dumps(summary, indent=2)) + "</pre>"]
        (tmp / "index.html").write_text(_page("agisim-replay allan", "\n".join(body)),
                                        encoding="utf-8")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return Path(out_dir)
