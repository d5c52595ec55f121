"""What a campaign run yields besides its outputs: flat metric columns from the run's stream.

Every metric is computed from the run's own concatenated chunk (the pipeline's output, with
the run's IMU errors, gimbal and geometry) and returns ``{"<metric>.<name>": value}``, values
float, int, str or None (not computable for this run, e.g. ``compare`` on a source that
recorded no IMU).

* ``stats``: per FRD axis, mean / SD (population) / min / max of the measured specific force
  ``f`` (m/s²) and angular rate ``omega`` (rad/s), and mean / SD of their errors
  (measured − true): ``stats.f_x_mean``, ``stats.omega_err_z_sd``, ``stats.samples``,
  ``stats.duration_s``.
* ``allan``: overlapping Allan deviation of the errors (measured − true, so a moving flight
  gives the sensor's noise) read off as in ``agisim-replay allan``: per sensor and axis the
  white noise (VRW m/s^1.5, ARW rad/s^0.5), bias instability and random walk, and their
  relative error against the run's IMU parameters: ``allan.gyro_x_white``,
  ``allan.accel_z_bias_instability_rel_err`` …
* ``validate``: the loosely coupled INS/GNSS filter of ``agisim-replay validate`` on the run
  (DESIGN §9 settings; ``[run.validate]`` takes virtual-GNSS fields such as ``rate_hz``,
  ``model``): RMSE ``validate.heading_rad``, ``validate.pos_n_m`` … (RMSE_KEYS), the span
  scored (``validate.t_start_s``, ``validate.t_end_s``) and the marked instants
  (``validate.event.<name>_s``).
* ``compare``: ``agisim-replay compare``'s statistics of the log's recorded IMU against the
  run's measured signals (meaningful with ``gimbal = "off"``; ``imu = "none"``, rate ≥ 4× the
  recorded one and the log's IMU offset give exactly ``compare``'s numbers):
  ``compare.gyro_air_x_corr``, ``compare.accel_ground_z_bias`` …, ``compare.imu``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import InputError, SourceError, UsageError
from ..records import ImuChunk

AXES = "xyz"
Metric = Callable[[dict[str, Any], ImuChunk, Any, Any, dict[str, Any]], tuple[dict[str, Any], dict[str, Any]]]


def needs_chunk(metrics: dict[str, dict[str, Any]]) -> bool:
    """True when a metric reads the run's samples (every metric does)."""
    return bool(metrics)


def source_attrs(metrics: dict[str, dict[str, Any]]) -> tuple[str, ...]:
    """Attributes of the truth source that the metrics read (kept by a worker's source cache)."""
    return ("recorded_imus", "nav") if "compare" in metrics else ()


def _per_axis(prefix: str, values: np.ndarray) -> dict[str, float]:
    return {f"{prefix}_{a}": float(v) for a, v in zip(AXES, values, strict=True)}


def stats(opts: dict[str, Any], ch: ImuChunk, cfg: Any, source: Any, described: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    out: dict[str, Any] = {"stats.samples": len(ch), "stats.duration_s": float(np.sum(ch.dt_s))}
    for name, meas, true in (("f", ch.meas.f_ibI_bI, ch.true.f_ibI_bI), ("omega", ch.meas.omega_ibI_bI, ch.true.omega_ibI_bI)):
        err = meas - true
        for stat, fn in (("mean", np.mean), ("sd", np.std), ("min", np.min), ("max", np.max)):
            for a, v in zip(AXES, fn(meas, axis=0), strict=True):
                out[f"stats.{name}_{a}_{stat}"] = float(v)
        for stat, fn in (("mean", np.mean), ("sd", np.std)):
            for a, v in zip(AXES, fn(err, axis=0), strict=True):
                out[f"stats.{name}_err_{a}_{stat}"] = float(v)
    return out, {}


def allan(opts: dict[str, Any], ch: ImuChunk, cfg: Any, source: Any, described: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    from ..commands.allan import FIGURES, allan_figures
    from ..core.imu_presets import preset

    out: dict[str, Any] = {}
    if len(ch) < 100:  # as the allan command: too short for any cluster size
        return out, {}
    params = preset(cfg.imu).with_overrides(dict(cfg.imu_options))
    tau0 = float(np.median(ch.dt_s))
    *_, figures = allan_figures(ch.meas.f_ibI_bI - ch.true.f_ibI_bI, ch.meas.omega_ibI_bI - ch.true.omega_ibI_bI,
                                tau0, params)
    for sensor, rows in figures.items():
        for axis, row in rows.items():
            for name in FIGURES:
                out[f"allan.{sensor}_{axis}_{name}"] = row[name]
                out[f"allan.{sensor}_{axis}_{name}_rel_err"] = row[f"{name}_rel_err"]
    return out, {}


def validate(opts: dict[str, Any], ch: ImuChunk, cfg: Any, source: Any, described: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    from ..validation import RMSE_KEYS, FilterConfig, GnssConfig, validate_chunk
    from ..validation.report import detect_events

    try:
        run = validate_chunk(ch, gnss=GnssConfig(**opts), filt=FilterConfig(), seed=int(cfg.seed))
    except ValueError as err:
        raise InputError(f"validate: {err}") from err
    out: dict[str, Any] = {f"validate.{k}": float(run.rmse[k]) for k in RMSE_KEYS}
    out["validate.t_start_s"] = float(run.errors.t_s[0])
    out["validate.t_end_s"] = float(run.errors.t_s[-1])
    # marked instants: a scenario's own (JSBSim: name -> s), else found in the truth (a log's
    # "events" are the estimator resets it removed, a list, not instants of the flight)
    named = described.get("events")
    events = dict(named) if isinstance(named, dict) and named else detect_events(ch.t_s, ch.platform.v_n, ch.platform.C_b_n)
    out.update({f"validate.event.{k}_s": float(v) for k, v in events.items()})
    return out, {"_validation": run}


def compare(opts: dict[str, Any], ch: ImuChunk, cfg: Any, source: Any, described: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    from ..commands.compare import align_chunk, pick_imu, statistics

    if getattr(source, "recorded_imus", None) is None:
        return {}, {}  # not a flight log
    try:
        imu = pick_imu(source, opts.get("imu"))
    except SourceError:
        return {}, {}  # a log without a recorded IMU
    except UsageError as err:
        raise UsageError(f"compare: {err}") from err
    al, meta = align_chunk(ch, ch.meas, float(cfg.imu_rate_hz), imu, getattr(source, "nav", None),
                           lowpass_hz=float(opts["lowpass_hz"]), air_height_m=float(opts["air_height_m"]),
                           air_speed_mps=float(opts["air_speed_mps"]))
    out: dict[str, Any] = {"compare.imu": imu.name}
    for kind, by_where in statistics(al).items():
        for where, by_axis in by_where.items():
            for axis, st in by_axis.items():
                for stat, v in st.items():
                    out[f"compare.{kind}_{where}_{axis}_{stat}"] = v
    out["compare.gyro_delay_s"] = meta["gyro_delay_s"]
    out["compare.lowpass_hz"] = meta["lowpass_hz"]
    for where, n in meta["samples"].items():
        out[f"compare.samples_{where}"] = n
    return out, {}


METRICS: dict[str, Metric] = {"stats": stats, "allan": allan, "validate": validate, "compare": compare}


def compute_metrics(metrics: dict[str, dict[str, Any]], ch: ImuChunk | None, cfg: Any, source: Any,
                    described: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metric columns, objects for the caller) of every metric named in ``metrics``."""
    cols: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    if ch is None:
        return cols, extra
    for name, opts in metrics.items():
        c, e = METRICS[name](opts, ch, cfg, source, described)
        cols.update(c)
        extra.update(e)
    return cols, extra
