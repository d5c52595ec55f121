"""List sources, outputs, gimbal profiles and IMU presets with their defaults; one preset in full.

``agisim-replay list`` prints one line per registered source, output, gimbal profile and IMU
preset, then the run defaults. ``agisim-replay list imu PRESET`` prints every parameter of the
preset in SI and in datasheet units, with the datasheet it cites.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from ..core.imu_presets import PRESETS, preset
from ..errors import UsageError, did_you_mean
from ..plugins import listing

EXAMPLE = 'agisim-replay list imu tactical'

ROLES = ("source", "output", "gimbal", "imu")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("role", nargs="?", help="only this kind: source, output, gimbal or imu")
    parser.add_argument("name", nargs="?", help="with 'imu': a preset to print in full (e.g. tactical)")


def defaults() -> list[tuple[str, str]]:
    """(setting, default) of a run: RunConfig's defaults and the synthetic motions' own."""
    from ..adapters.sources.synthetic import COMMON, MOTIONS
    from ..pipeline import RunConfig

    cfg = RunConfig()
    out = [(f.name, repr(getattr(cfg, f.name))) for f in dataclasses.fields(cfg)
           if f.name not in ("source", "outputs") and not isinstance(getattr(cfg, f.name), dict)]
    motion = ", ".join(f"{m}: " + " ".join(f"{k}={v:g}" for k, v in p.items()) for m, p in MOTIONS.items())
    common = " ".join(f"{k}={v:g}" for k, v in COMMON.items() if np.isfinite(v))
    out.append(("synthetic:", f"{common} (s, deg, m); {motion} (m/s, deg/s)"))
    return out


def _fmt(v: np.ndarray) -> str:
    v = np.asarray(v, dtype=float)
    if v.ndim == 0 or np.all(v == v.flat[0]):
        return f"{float(v.flat[0]):.6g}"
    return "[" + ", ".join(f"{x:.6g}" for x in v.ravel()) + "]"


def preset_table(name: str) -> list[str]:
    """Every parameter of preset ``name``: SI value and unit, datasheet value and unit, meaning."""
    from ..units import IMU_UNITS, datasheet_value

    p = preset(name)
    lines = [f"IMU preset {name}: {p.source or '-'}", ""]
    rows = [("parameter", "SI", "SI unit", "datasheet", "unit", "meaning")]
    for field, (si, unit, what) in IMU_UNITS.items():
        val = np.asarray(getattr(p, field), dtype=float)
        rows.append((field, _fmt(val), si or "-", _fmt(datasheet_value(field, val)), unit, what))
    for mat, (scale, kind) in p.random_matrices.items():
        si, unit, _ = IMU_UNITS[mat]
        rows.append((f"{mat} (random)", f"{scale:g}", si or "-", _fmt(datasheet_value(mat, scale)), unit,
                     f"+ scale x uniform [0, 1) per element ({kind} matrix), drawn from the seed"))
    w = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        lines.append("  ".join(c.ljust(w[i]) if i < 5 else c for i, c in enumerate(r)))
    return lines


def run(args: argparse.Namespace) -> int:
    if args.role is not None and args.role not in ROLES:
        raise UsageError(f"list: unknown kind {args.role!r}{did_you_mean(args.role, ROLES)} (use {', '.join(ROLES)})")
    if args.name is not None:
        if args.role != "imu":
            raise UsageError("list: only 'list imu PRESET' takes a name")
        print("\n".join(preset_table(args.name)))
        return 0
    for role, key, desc in listing():
        if args.role in (None, role):
            print(f"{role:8s} {key:18s} {desc}")
    if args.role in (None, "imu"):
        for name, p in PRESETS.items():
            print(f"{'imu':8s} {name:18s} {p.source}")
    if args.role is None:
        print("\ndefaults:")
        for k, v in defaults():
            print(f"  {k:14s} {v}")
    return 0
