"""The sensing stage of a run from its configuration (reads the files a spec names).

``vibration`` (``--vibration``):

* ``none`` (default): no vibration;
* ``fit``: fitted to the residual of the run's own log (recorded − simulated IMU, what
  ``compare`` computes), see :mod:`agisim_replay.core.vibration_fit`; needs a log source with a
  recorded IMU;
* ``psd:FILE.csv``: a broadband PSD: a header row naming the columns ``f_hz`` and
  ``accel_x, accel_y, accel_z`` ((m/s²)²/Hz) and/or ``gyro_x, gyro_y, gyro_z`` ((rad/s)²/Hz), then
  one row per frequency (increasing, from >= 0 Hz; ``#`` starts a comment), one-sided,
  continuous-time, at the sensor;
* ``model:FILE.toml`` (or a path ending in ``.toml``): a full model (PSD, lines, envelope) as
  ``compare --vibration fit --vibration-out FILE.toml`` writes it;
* an inline table (config files, ``compare``): the same fields as the TOML model.

``front_end`` (``--front-end``): ``none`` (today's ideal interval averages), ``icm-42688-p``,
``bmi088`` (:mod:`agisim_replay.core.frontend`), read by the host as ``front_end_mode``
(``integrate``, PX4's ``sensor_combined``; or ``sample``) with ``front_end_options``.
"""

from __future__ import annotations

import csv
import io
import math
import os
import tomllib
from typing import Any

import numpy as np

from .core.frontend import front_end
from .core.sensing import SensingStage
from .core.vibration import MotorSignal, SensorVibration, VibrationModel, model_from_dict
from .errors import InputError, SinkError, UsageError

PSD_COLUMNS = {"accel": ("accel_x", "accel_y", "accel_z"), "gyro": ("gyro_x", "gyro_y", "gyro_z")}


def read_psd_csv(path: str) -> VibrationModel:
    """A broadband-only model from a PSD CSV (see the module docstring)."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise UsageError(f"vibration PSD file {path} not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read vibration PSD file {path}: {err}") from err
    rows = [r for r in csv.reader(io.StringIO(text)) if r and not r[0].lstrip().startswith("#")]
    if len(rows) < 3:
        raise InputError(f"{path}: a PSD file needs a header row and at least two frequencies")
    head = [c.strip() for c in rows[0]]
    if "f_hz" not in head:
        raise InputError(f"{path}: the header must name an f_hz column (got {', '.join(head)})")
    known = {"f_hz", *PSD_COLUMNS["accel"], *PSD_COLUMNS["gyro"]}
    unknown = [c for c in head if c not in known]
    if unknown:
        raise InputError(f"{path}: unknown column(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:]], dtype=float)
    except ValueError as err:
        raise InputError(f"{path}: not a number in the PSD table ({err})") from err
    if data.shape[1] != len(head):
        raise InputError(f"{path}: every row needs {len(head)} values")
    col = {c: data[:, i] for i, c in enumerate(head)}
    parts: dict[str, SensorVibration | None] = {}
    for name, cols in PSD_COLUMNS.items():
        have = [c in col for c in cols]
        if any(have) and not all(have):
            raise InputError(f"{path}: give all of {', '.join(cols)} or none")
        parts[name] = None
        if all(have):
            try:
                parts[name] = SensorVibration(col["f_hz"], np.column_stack([col[c] for c in cols]))
            except UsageError as err:
                raise InputError(f"{path}: {err}") from err
    if parts["accel"] is None and parts["gyro"] is None:
        raise InputError(f"{path}: no accel_* or gyro_* columns")
    return VibrationModel(parts["accel"], parts["gyro"], f"PSD file {os.path.basename(path)}")


def read_model_toml(path: str) -> VibrationModel:
    """A full model from a TOML file (:meth:`VibrationModel.to_dict` form)."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise UsageError(f"vibration model file {path} not found") from None
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise InputError(f"cannot read vibration model {path}: {err}") from err
    return model_from_dict(data, f"vibration model {path}")


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        x = float(v)
        if math.isnan(x):
            raise ValueError("NaN has no place in a vibration model")
        return repr(x) if math.isfinite(x) else ("inf" if x > 0 else "-inf")
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def write_model_toml(model: VibrationModel, path: str, overwrite: bool = False) -> None:
    """Write ``model`` as TOML (atomically: ``PATH.partial`` renamed)."""
    if os.path.exists(path) and not overwrite:
        raise SinkError(f"{path} exists (remove it first)")
    d = model.to_dict()
    lines = [f"source = {_toml_value(d.get('source', ''))}"]
    for name in ("accel", "gyro"):
        if name not in d:
            continue
        t = d[name]
        lines += ["", f"[{name}]", f"f_hz = {_toml_value(t['f_hz'])}", f"psd = {_toml_value(t['psd'])}",
                  "", f"[{name}.envelope]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in t["envelope"].items()]
        for ln in t["lines"]:
            lines += ["", f"[[{name}.lines]]"] + [f"{k} = {_toml_value(v)}" for k, v in ln.items()]
    tmp = path + ".partial"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n")
        os.replace(tmp, path)
    except OSError as err:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise SinkError(f"cannot write {path}: {err.strerror or err}") from err


def resolve_vibration(spec: str | dict[str, Any], source: Any = None, config: Any = None) -> VibrationModel | None:
    """The vibration model a ``vibration`` setting names (None for "none")."""
    if isinstance(spec, dict):
        return model_from_dict(spec, "inline vibration model")
    if not isinstance(spec, str):
        raise UsageError(f"vibration must be a string or a table, got {spec!r}")
    if spec in ("none", ""):
        return None
    if spec == "fit":
        if source is None or not callable(getattr(source, "recorded_imus", None)):
            raise UsageError("--vibration fit needs a flight log with a recorded IMU (.bin, .tlog, .ulg)")
        from .commands.compare import fit_source_vibration

        return fit_source_vibration(source)
    if spec.startswith("psd:"):
        return read_psd_csv(spec[4:])
    if spec.startswith("model:"):
        return read_model_toml(spec[6:])
    if spec.endswith(".toml"):
        return read_model_toml(spec)
    raise UsageError(f"unknown vibration {spec!r} (none, fit, psd:FILE.csv, model:FILE.toml)")


def motor_signal_of(source: Any) -> MotorSignal | None:
    """The source's motor signal (``motor_signal()`` of log sources), or None."""
    getter = getattr(source, "motor_signal", None)
    return getter() if callable(getter) else None


def sensing_stages(config: Any, source: Any, instances: list[tuple[float, int, int]]) -> list[SensingStage | None]:
    """The sensing stage of each IMU instance of a run, ``instances`` = (rate Hz, seed, seed
    stream) each: one vibration model and front end for all (a fit is made once), every stage in
    its instance's own seed stream. All None when the run has neither vibration nor a front end:
    the output is then today's, bit for bit."""
    fe = front_end(config.front_end, dict(config.front_end_options), config.front_end_mode)
    vib = resolve_vibration(config.vibration, source, config)
    if fe is None and vib is None:
        return [None] * len(instances)
    motor = motor_signal_of(source) if vib is not None else None
    return [SensingStage(vib, fe, float(rate), int(seed), int(stream), motor) for rate, seed, stream in instances]


__all__ = ["sensing_stages", "resolve_vibration", "read_psd_csv", "read_model_toml", "write_model_toml",
           "motor_signal_of", "PSD_COLUMNS"]
