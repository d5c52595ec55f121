"""Presets of the magnetometer, barometer and airspeed sensors. Each names the datasheet figures
it uses (``source``); what a datasheet does not give is marked assumed.

Conversions: 1 gauss = 1e-4 T; 1 mbar = 1 hPa = 100 Pa; 1 psi = 6894.757 Pa. A datasheet's
"accuracy ±X" is taken as ±3 SD of the turn-on offset (as the IMU presets do).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..errors import UsageError
from .sensors import SensorParams


@dataclass(frozen=True)
class SensorPreset:
    """A named preset of one sensor kind ("mag", "baro", "airspeed"): the parameters of its
    value (``main``: field T, pressure Pa, differential pressure Pa), of the barometer's
    temperature (``temp``, K), and the figures they came from."""

    kind: str
    main: SensorParams
    source: str
    temp: SensorParams | None = None


PSI = 6894.757
PRESETS: dict[str, SensorPreset] = {
    "hmc5883l": SensorPreset(
        "mag",
        # Honeywell HMC5883L datasheet: "2 milli-gauss field resolution" (noise floor, SD of 100
        # samples, no averaging), 12-bit ADC, gain 1090 LSb/gauss (default ±1.3 Ga: 0.92 mG/LSb).
        # Output resolution is not applied (lsb 0): the bridges send floats; set lsb = 9.2e-8 T
        # to quantise as the chip does (values then repeat, as on a real sensor).
        SensorParams(width=3, white_sd=2e-3 * 1e-4),
        "Honeywell HMC5883L datasheet: noise floor 2 mG (SD, 100 samples); 0.92 mG/LSb at the "
        "default gain (not applied); no offset (hard/soft iron are the airframe's: set offset, scale)",
    ),
    "ms5611": SensorPreset(
        "baro",
        # TE Connectivity MS5611-01BA03 datasheet: resolution (RMS) 0.065/0.042/0.027/0.018/0.012
        # mbar at OSR 256/512/1024/2048/4096 (OSR 1024 taken); accuracy ±1.5 mbar at 25 °C
        # (turn-on offset SD 0.5 mbar); long-term stability ±1 mbar/yr (negligible in a flight).
        # Drift within a flight (temperature) is not a datasheet figure: 0.1 mbar over 300 s assumed.
        SensorParams(width=1, white_sd=2.7, bias_sd=50.0, gm_sd=10.0, gm_tau_s=300.0),
        "TE MS5611-01BA03 datasheet: RMS resolution 0.027 mbar at OSR 1024, accuracy ±1.5 mbar "
        "(25 °C); temperature resolution < 0.01 °C, accuracy ±0.8 °C; drift 0.1 mbar/300 s assumed",
        temp=SensorParams(width=1, white_sd=0.01, bias_sd=0.8 / 3.0),
    ),
    "ms4525do": SensorPreset(
        "airspeed",
        # TE Connectivity MS4525DO (001PD, ±1 psi differential) datasheet: 14-bit output over
        # 10 %..90 % of the counts for -1..+1 psi, i.e. 2 psi / 13107 counts = 1.05 Pa/count
        # (not applied: lsb 0). Noise and zero offset are not datasheet figures: 1 count (1.05 Pa)
        # RMS assumed; the autopilots zero the offset at boot, so none is set.
        SensorParams(width=1, white_sd=2 * PSI / 13107),
        "TE MS4525DO-DS5AI001DP datasheet: ±1 psi, 14-bit over 10..90 % of full scale "
        "(1.05 Pa/count, not applied); noise 1 count RMS assumed",
    ),
    "none": SensorPreset("any", SensorParams(width=1), "error-free", SensorParams(width=1)),
}
DEFAULTS = {"mag": "hmc5883l", "baro": "ms5611", "airspeed": "ms4525do"}


def sensor_preset(kind: str, name: str | None) -> SensorPreset:
    """The preset ``name`` of sensor ``kind`` (None: the default of that kind)."""
    name = DEFAULTS[kind] if name is None else name
    p = PRESETS.get(name)
    if p is None or p.kind not in (kind, "any"):
        known = [k for k, v in PRESETS.items() if v.kind in (kind, "any")]
        raise UsageError(f"unknown {kind} preset {name!r} (known: {', '.join(known)})")
    if p.kind == "any":  # "none": error-free, of the kind's width
        w = 3 if kind == "mag" else 1
        return SensorPreset(kind, SensorParams(width=w), p.source, SensorParams(width=1))
    return p


def preset_names(kind: str) -> list[str]:
    return [k for k, v in PRESETS.items() if v.kind in (kind, "any")]


def describe(kind: str, name: str | None) -> dict[str, Any]:
    p = sensor_preset(kind, name)
    return {"kind": kind, "preset": name or DEFAULTS[kind], "source": p.source}


#: keys of a ``[sensors.<kind>]`` table besides the SensorParams fields
_TABLE_KEYS = {"mag": {"preset", "field", "year"}, "baro": {"preset", "temp"}, "airspeed": {"preset", "wind_n_mps"}}


def _merge(kind: str, base: dict[str, Any], need: dict[str, Any], who: str) -> dict[str, Any]:
    out = dict(base)
    for k, v in need.items():
        if k in out and _differs(out[k], v):
            raise UsageError(f"sensor {kind}: {who} needs {k}={v!r}, but the run sets {k}={out[k]!r}")
        out[k] = v
    return out


def _differs(a: Any, b: Any) -> bool:
    try:
        import numpy as np

        return not np.array_equal(np.asarray(a), np.asarray(b))
    except (TypeError, ValueError):
        return bool(a != b)


def sensor_setup(tables: dict[str, Any] | None, needs: list[tuple[str, dict[str, dict[str, Any]]]]) -> Any:
    """The :class:`~agisim_replay.core.sensors.SensorSetup` of one IMU instance, or None.

    tables: the run's ``[sensors]`` config: ``{kind: {preset, options...}}`` for kind in mag,
    baro, airspeed (a table enables its sensor); needs: (output, its ``sensor_needs()``) of the
    outputs that carry the instance (each enables what it reads, with the options it sets).
    """
    import numpy as np

    from .sensors import SENSORS, FieldModel, SensorSetup, with_overrides

    tables = dict(tables or {})
    unknown = sorted(set(tables) - set(SENSORS))
    if unknown:
        raise UsageError(f"unknown sensor(s) in [sensors]: {', '.join(unknown)} (known: {', '.join(SENSORS)})")
    wanted: dict[str, dict[str, Any]] = {}
    for kind in SENSORS:
        if kind in tables:
            t = tables[kind]
            if not isinstance(t, dict):
                raise UsageError(f"[sensors.{kind}] must be a table of options")
            wanted[kind] = dict(t)
    for who, need in needs:
        for kind, opts in need.items():
            if kind not in SENSORS:
                raise UsageError(f"{who} needs an unknown sensor {kind!r}")
            wanted[kind] = _merge(kind, wanted.get(kind, {}), dict(opts), who)
    if not wanted:
        return None
    setup = SensorSetup()
    for kind, opts in wanted.items():
        opts = dict(opts)
        preset = sensor_preset(kind, opts.pop("preset", None))
        extra = {k: opts.pop(k) for k in list(opts) if k in _TABLE_KEYS[kind]}
        main = with_overrides(preset.main, opts, f"[sensors.{kind}]")
        if kind == "mag":
            setup.mag = main
            setup.field_model = FieldModel(extra.get("field", "wmm"), extra.get("year"))
        elif kind == "baro":
            setup.baro = main
            temp = extra.get("temp", {})
            if not isinstance(temp, dict):
                raise UsageError("[sensors.baro] temp must be a table of temperature options")
            setup.temp = with_overrides(preset.temp, temp, "[sensors.baro.temp]") if preset.temp is not None else None
        else:
            setup.airspeed = main
            wind = np.broadcast_to(np.asarray(extra.get("wind_n_mps", [0.0, 0.0, 0.0]), dtype=float), (3,)).copy()
            if not np.all(np.isfinite(wind)):
                raise UsageError(f"wind_n_mps must be 3 finite numbers, got {extra.get('wind_n_mps')!r}")
            setup.wind_n_mps = wind
    return setup
