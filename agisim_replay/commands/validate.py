"""Validate like the paper: loosely coupled INS/GNSS on the simulated IMU, gimbal ON and OFF.

``agisim-replay validate SOURCE [--json] [--report DIR] [--seeds N]`` simulates the IMU on the
source's flight with the gimbal profile (ON) and with the gimbal off (the IMU on the
airframe), runs a 15-state loosely coupled INS/GNSS filter aided by a virtual GNSS
co-located with the IMU (paper Fig. 2), and prints the paper's Table 4 (RMSE of heading,
position N/E/D, velocity N/E/D) as mean ± sd over the seeds beside the paper's values.
Filter and GNSS settings are DESIGN §9's defaults (Groves' demo settings), not tuned.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from typing import Any

import numpy as np

from ..errors import InputError, UsageError
from ..validation import (
    INITIAL_ATTITUDE_ERROR_DEG,
    PAPER_TABLE4,
    RMSE_KEYS,
    FilterConfig,
    GnssConfig,
)

CASES = (("gimbal_off", "OFF"), ("gimbal_on", "ON"))
#: the flight the paper's Table 4 belongs to: its numbers are shown only beside this source
PAPER_SOURCE = "jsbsim:c310-paper"


def is_paper_flight(source: str) -> bool:
    """True for the paper's own flight (``jsbsim:c310-paper`` without changed parameters)."""
    return source.strip() == PAPER_SOURCE
_UNITS = {"heading_rad": ("heading [mrad]", 1e3), "pos_n_m": ("pos N [m]", 1.0),
          "pos_e_m": ("pos E [m]", 1.0), "pos_d_m": ("pos D [m]", 1.0),
          "vel_n_mps": ("vel N [m/s]", 1.0), "vel_e_mps": ("vel E [m/s]", 1.0),
          "vel_d_mps": ("vel D [m/s]", 1.0)}


EXAMPLE = 'agisim-replay validate jsbsim:c310-paper --report out/validate'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source",
                   help="truth source, e.g. jsbsim:c310-paper, synthetic:turn, flight.tlog")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--report", metavar="DIR", help="write PNG plots and index.html into DIR")
    p.add_argument("--overwrite", action="store_true", help="replace an existing report folder")
    p.add_argument("--seeds", type=int, default=5, metavar="N",
                   help="number of seeds (IMU and GNSS errors) to average over (default 5)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="first seed (default 0)")
    p.add_argument("--imu", default="paper-table2", help="IMU error preset (default paper-table2)")
    p.add_argument("--gimbal", default="sine",
                   help="gimbal profile for the ON case (default sine: paper Table 3)")
    p.add_argument("--rate", type=float, default=200.0, metavar="HZ", help="IMU rate (default 200)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds of the source to use (default: all)")
    p.add_argument("--kinematics", choices=("exact", "paper"), default="exact")
    p.add_argument("--gnss-model", choices=("ls", "white"), default="ls",
                   help="virtual GNSS error model (default ls: least-squares fix, Groves' errors)")
    p.add_argument("--gnss-rate", type=float, default=2.0, metavar="HZ",
                   help="virtual GNSS fix rate (default 2)")
    from ..campaign.engine import add_engine_arguments

    add_engine_arguments(p)  # the seeds run as a campaign (gimbal off/on x seeds) on Dask


def _settings(args: argparse.Namespace, gcfg: GnssConfig, fcfg: FilterConfig,
              seeds: list[int]) -> dict[str, Any]:
    return {
        "source": args.source, "imu": args.imu, "gimbal_on_profile": args.gimbal,
        "imu_rate_hz": args.rate, "kinematics": args.kinematics, "duration_s": args.duration,
        "seeds": seeds, "gnss": asdict(gcfg), "filter": asdict(fcfg),
        "initial_attitude_error_deg": list(INITIAL_ATTITUDE_ERROR_DEG),
        "notes": "filter/GNSS settings: DESIGN §9 defaults (Groves' loosely coupled demo); "
                 "GNSS co-located with the IMU; RMSE over every IMU sample from the first fix",
    }


def with_imu_errors(chunk: Any, imu: str, seed: int) -> Any:
    """``chunk`` with its ``meas`` signals re-drawn from its ``true`` ones for preset ``imu``
    and ``seed`` (the pipeline's own error model on one constant-rate segment): one flight
    re-seeded, equal to a run of the pipeline with that preset and seed."""
    from dataclasses import replace

    from ..core.imu_errors import apply_errors, build_model, initial_carry
    from ..core.imu_presets import preset

    dt = np.asarray(chunk.dt_s)
    if len(dt) and np.ptp(dt) > 1e-9 * float(dt[0]):
        raise InputError("validate: the IMU interval varies; re-seeding needs a constant rate")
    model = build_model(preset(imu), seed)
    meas, _ = apply_errors(chunk.true, float(dt[0]), model, initial_carry(model))
    return replace(chunk, meas=meas)


def evaluate(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any],
                                                dict[str, float]]:
    """Run every seed and case as a campaign (one run per case and seed, metric ``validate``)
    on the engine of ``args``. Returns (summary JSON, first-seed chunks, first-seed runs,
    marked instants)."""
    rows, gcfg, fcfg, seeds = _campaign_rows(args)
    per: dict[str, list[dict[str, float]]] = {k: [] for k, _ in CASES}
    chunks: dict[str, Any] = {}
    runs: dict[str, Any] = {}
    spans: dict[str, list[float]] = {}
    events: dict[str, float] = {}
    for s in seeds:
        for key, _ in CASES:
            row = rows[(key, s)]
            per[key].append({k: row[f"validate.{k}"] for k in RMSE_KEYS})
            spans[key] = [row["validate.t_start_s"], row["validate.t_end_s"]]
            if s == seeds[0]:
                if not events:
                    events = {k[len("validate.event."):-2]: v for k, v in row.items() if k.startswith("validate.event.")}
                if "_chunk" in row:
                    chunks[key], runs[key] = row["_chunk"], row["_validation"]
    summary: dict[str, Any] = {}
    paper = is_paper_flight(args.source)
    for key, _ in CASES:
        arr = np.array([[r[k] for k in RMSE_KEYS] for r in per[key]])
        mean = arr.mean(axis=0)
        sd = arr.std(axis=0, ddof=1) if len(arr) > 1 else np.zeros(len(RMSE_KEYS))
        summary[key] = {
            "rmse": dict(zip(RMSE_KEYS, map(float, mean), strict=True)),
            "rmse_sd": dict(zip(RMSE_KEYS, map(float, sd), strict=True)),
            "rmse_per_seed": per[key],
        }
        if not paper:
            continue
        summary[key] |= {
            "paper_rmse": PAPER_TABLE4[key],
            "ratio_to_paper": {k: float(m / PAPER_TABLE4[key][k])
                               for k, m in zip(RMSE_KEYS, mean, strict=True)},
            # where the paper's single run falls among our seeds (% of seeds below it): a
            # published value between ~5 and ~95 is an ordinary draw of this simulation
            "paper_percentile": {k: float(100.0 * np.mean((arr[:, i] < PAPER_TABLE4[key][k])
                                                          + 0.5 * (arr[:, i] == PAPER_TABLE4[key][k])))
                                 for i, k in enumerate(RMSE_KEYS)},
        }
    summary["paper_flight"] = paper
    summary["settings"] = _settings(args, gcfg, fcfg, seeds)
    summary["span_s"] = spans
    summary["events_s"] = events
    return summary, chunks, runs, events


def _campaign_rows(args: argparse.Namespace) -> tuple[dict[tuple[str, int], dict[str, Any]], GnssConfig, FilterConfig, list[int]]:
    """The campaign of ``validate``: {(case, seed): row}, and the settings it ran with."""
    import os

    from ..campaign import plan_from_dict
    from ..campaign.engine import CampaignProgress, dask_client, engine_options, run_specs, stderr_log
    from ..campaign.plan import check_runs

    if args.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {args.seeds}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    try:
        gcfg = GnssConfig(rate_hz=args.gnss_rate, model=args.gnss_model)
    except ValueError as err:
        raise UsageError(str(err)) from err
    fcfg = FilterConfig()
    seeds = list(range(args.seed, args.seed + args.seeds))
    profiles = {"gimbal_off": "off", "gimbal_on": args.gimbal}
    base: dict[str, Any] = {"source": args.source, "imu": args.imu, "imu_rate_hz": args.rate,
                            "kinematics": args.kinematics}
    if args.duration is not None:
        base["duration_s"] = args.duration
    plan = plan_from_dict({"base": base, "matrix": {"gimbal": list(dict.fromkeys(profiles.values())), "seed": seeds},
                           "run": {"metrics": ["validate"], "validate": {"rate_hz": gcfg.rate_hz, "model": gcfg.model}}},
                          "validate", base_dir=os.getcwd())
    check_runs(plan)
    engine = engine_options(args)
    tty = sys.stderr.isatty()  # notes and progress on a terminal only: stdout/stderr stay the table
    found: dict[tuple[str, int], dict[str, Any]] = {}
    with dask_client(engine, stderr_log if tty else None) as client:
        run_specs(client, plan.runs, out_dir=None, on_row=lambda spec, row: found.__setitem__(
                      (spec.axes["gimbal"], spec.axes["seed"]), row),
                  progress=CampaignProgress(len(plan.runs), 0, sys.stderr) if tty else None,
                  return_chunk=lambda spec: bool(args.report) and spec.axes["seed"] == seeds[0],
                  retries=None if engine.scheduler else engine.retries)
    if len(found) < len(plan.runs):
        raise KeyboardInterrupt
    rows: dict[tuple[str, int], dict[str, Any]] = {}
    for spec in plan.runs:  # plan order: the first failed run's error is the one reported
        row = found[(spec.axes["gimbal"], spec.axes["seed"])]
        if row["status"] != "ok":
            raise InputError(row["error"])
    for case, prof in profiles.items():
        for s in seeds:
            rows[(case, s)] = found[(prof, s)]
    return rows, gcfg, fcfg, seeds


def table(summary: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Table 4 rows: ours (mean ± sd) and the paper's, OFF then ON."""
    headers = ["gimbal", "source"] + [_UNITS[k][0] for k in RMSE_KEYS]
    rows = []
    n = len(summary["settings"]["seeds"])
    for key, lab in CASES:
        res = summary[key]
        ours = []
        for k in RMSE_KEYS:
            scale = _UNITS[k][1]
            m, sd = res["rmse"][k] * scale, res["rmse_sd"][k] * scale
            ours.append(f"{m:.3f} ± {sd:.3f}" if n > 1 else f"{m:.3f}")
        rows.append([lab, f"ours ({n} seed{'s' if n > 1 else ''})"] + ours)
        if "paper_percentile" not in res:  # not the paper's flight: its numbers do not apply
            continue
        rows.append([lab, "paper"] + [f"{PAPER_TABLE4[key][k] * _UNITS[k][1]:.3f}"
                                      for k in RMSE_KEYS])
        rows.append([lab, "paper's percentile"] + [f"{res['paper_percentile'][k]:.0f} %" for k in RMSE_KEYS])
    return headers, rows


def format_table(headers: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    line = "  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    summary, chunks, runs, events = evaluate(args)
    headers, rows = table(summary)
    if args.report:
        from ..core.imu_errors import build_model, white_noise_sd
        from ..core.imu_presets import preset
        from ..validation.report import write_validation_report

        noise = white_noise_sd(build_model(preset(args.imu), args.seed), 1.0 / args.rate)
        write_validation_report(args.report, chunks=chunks, runs=runs, table_headers=headers,
                                table_rows=rows, summary=summary, events=events,
                                overwrite=args.overwrite, noise_sd=noise)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        what = "Table 4 — navigation RMSE" if summary["paper_flight"] else "navigation RMSE (Table 4 quantities)"
        print(f"{what} on {args.source} (mean ± sd over seeds "
              f"{summary['settings']['seeds'][0]}..{summary['settings']['seeds'][-1]})")
        if not summary["paper_flight"]:
            print(f"(the paper's values belong to its own flight, {PAPER_SOURCE}, and are not shown)")
        print(format_table(headers, rows))
        if args.report:
            print(f"report: {args.report}/index.html", file=sys.stderr)
    return 0
