"""Allan deviation of a static run: noise figures read off beside the IMU preset's.

``agisim-replay allan SOURCE [--imu PRESET] [--duration S] [--rate HZ] [--json] [--report DIR]``
simulates the IMU (gimbal off) on SOURCE — normally ``synthetic:static?duration=3600`` —
computes the overlapping Allan deviation of the measured specific force and angular rate per
axis, and reads off velocity/angle random walk (slope −1/2 at τ = 1 s), bias instability (flat
part / 0.664) and acceleration/rate random walk (slope +1/2 at τ = 3 s), set beside the
preset's values. ``--errors`` analyses measured − true instead (for a moving source).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from ..errors import UsageError
from ..validation.allan import allan_deviation, read_off

#: read-off name -> (preset field for accelerometers, for gyros, accel unit, gyro unit)
FIGURES = {
    "white": ("accel_vrw", "gyro_arw", "m/s^1.5", "rad/s^0.5"),
    "bias_instability": ("accel_bi_sd", "gyro_bi_sd", "m/s^2", "rad/s"),
    "random_walk": ("accel_rw", "gyro_rrw", "m/s^2.5", "rad/s^1.5"),
}
_LABEL = {"white": "white noise (VRW/ARW)", "bias_instability": "bias instability",
          "random_walk": "random walk (AcRW/RRW)"}


EXAMPLE = 'agisim-replay allan "synthetic:static?duration=3600" --imu tactical'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="truth source, normally synthetic:static?duration=3600")
    p.add_argument("--imu", default="paper-table2", help="IMU error preset (default paper-table2)")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="IMU rate (default 100)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds of the source to use (default: all of it)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--errors", action="store_true",
                   help="analyse measured − true signals (for a source that is not static)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--report", metavar="DIR", help="write allan.png and index.html into DIR")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report folder")


def allan_figures(f: np.ndarray, w: np.ndarray, tau0_s: float, params: Any) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """Allan deviation of specific force ``f`` (N, 3) m/s² and angular rate ``w`` (N, 3) rad/s
    sampled every ``tau0_s``, and the figures read off per sensor and axis beside the preset
    ``params``. Returns (tau (T,), adev_f (T, 3), adev_w (T, 3), {"accel"|"gyro": {axis: row}})."""
    tau, ad_f = allan_deviation(f, tau0_s)
    _, ad_w = allan_deviation(w, tau0_s)
    figures: dict[str, Any] = {}
    for sensor, ad, col in (("accel", ad_f, 0), ("gyro", ad_w, 1)):
        figures[sensor] = {}
        for k, axis in enumerate("xyz"):
            fig = read_off(tau, ad[:, k], duration_s=tau0_s * len(f))
            row: dict[str, Any] = {"tau_bias_instability_s": fig.tau_min_s}
            for name, spec in FIGURES.items():
                val = getattr(fig, name)
                ref = float(np.asarray(getattr(params, spec[col]))[k])
                row[name] = val
                row[f"{name}_preset"] = ref
                row[f"{name}_rel_err"] = (val / ref - 1.0) if (
                    val is not None and ref > 0) else None
                row[f"{name}_unit"] = spec[2 + col]
            figures[sensor][axis] = row
    return tau, ad_f, ad_w, figures


def analyse(args: argparse.Namespace) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray]:
    """Simulate and read off. Returns (summary, tau (T,), adev_f (T, 3), adev_w (T, 3))."""
    from ..core.imu_presets import preset
    from ..pipeline import simulate

    if args.rate <= 0:
        raise UsageError(f"--rate must be > 0, got {args.rate}")
    params = preset(args.imu)
    chunk = simulate(args.source, gimbal="off", imu=args.imu, seed=args.seed,
                     imu_rate_hz=args.rate, duration_s=args.duration)
    if len(chunk) < 100:
        raise UsageError(f"allan: only {len(chunk)} samples; use a longer run (--duration)")
    f, w = chunk.meas.f_ibI_bI, chunk.meas.omega_ibI_bI
    if args.errors:
        f, w = f - chunk.true.f_ibI_bI, w - chunk.true.omega_ibI_bI
    moving = float(np.max(np.ptp(chunk.true.omega_ibI_bI, axis=0)))
    tau0 = float(np.median(chunk.dt_s))
    tau, ad_f, ad_w, figures = allan_figures(f, w, tau0, params)
    summary = {
        "source": args.source, "imu": args.imu, "imu_rate_hz": args.rate, "seed": args.seed,
        "duration_s": float(chunk.t_s[-1] - chunk.t_s[0] + chunk.dt_s[0]),
        "signals": "measured - true" if args.errors else "measured",
        "true_rate_peak_to_peak_rad_s": moving,
        "preset_source": params.source,
        "figures": figures,
        "tau_s": tau.tolist(), "adev_accel_mps2": ad_f.tolist(), "adev_gyro_radps": ad_w.tolist(),
    }
    if not args.errors and moving > 1e-6:
        summary["warning"] = ("the source is not static (true angular rate varies by "
                              f"{moving:.2g} rad/s); use --errors or a static source")
    return summary, tau, ad_f, ad_w


def table(summary: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    headers = ["sensor", "axis", "figure", "read off", "preset", "rel. error", "unit"]
    rows = []
    for sensor in ("accel", "gyro"):
        for axis, row in summary["figures"][sensor].items():
            for name in FIGURES:
                val, ref = row[name], row[f"{name}_preset"]
                rel = row[f"{name}_rel_err"]
                rows.append([sensor, axis, _LABEL[name],
                             "not seen" if val is None else f"{val:.4g}",
                             "—" if ref == 0 else f"{ref:.4g}",
                             "" if rel is None else f"{100 * rel:+.1f} %", row[f"{name}_unit"]])
    return headers, rows


def run(args: argparse.Namespace) -> int:
    from .validate import format_table

    summary, tau, ad_f, ad_w = analyse(args)
    headers, rows = table(summary)
    if args.report:
        from ..core.imu_presets import preset
        from ..validation.report import write_allan_report

        p = preset(args.imu)

        def line(fig: str, col: int) -> float:
            return float(np.max(np.asarray(getattr(p, FIGURES[fig][col]))))

        lines = {sensor: (line("white", col), line("bias_instability", col), line("random_walk", col))
                 for sensor, col in (("accel", 0), ("gyro", 1))}
        write_allan_report(args.report, tau=tau, adev_f=ad_f, adev_w=ad_w, table_headers=headers,
                           table_rows=rows, summary=summary,
                           title=f"{args.imu} on {args.source}", overwrite=args.overwrite, preset=lines)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"Allan deviation: {args.imu} on {args.source}, {summary['duration_s']:.0f} s at "
              f"{args.rate:g} Hz ({summary['signals']} signals)")
        print(format_table(headers, rows))
        if "warning" in summary:
            print(f"warning: {summary['warning']}", file=sys.stderr)
    return 0
