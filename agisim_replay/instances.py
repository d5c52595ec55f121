"""IMU instances of a run: several IMUs from one truth (DESIGN §1), and which output carries which.

A real aircraft with a gimbal carries the autopilot's IMU on the airframe and the payload IMU on
the gimbal. A run therefore defines IMU *instances*, each with

* ``name`` (letters, digits, ``_``; it names the instance's MCAP namespace ``/imu/<name>/...``),
* ``mount``: ``gimbal`` (the chain's b_I) or ``body`` (fixed to the airframe b_c at the lever arm
  ``l_bcbI_bc`` m from the b_c origin, resolved in b_c, with the mounting ``C_bI_bc``),
* ``preset`` and ``options`` (the IMU error model, as ``imu`` / ``imu_options``),
* ``seed`` and ``stream`` (the error draws come from seed stream ``stream`` of ``seed``,
  :func:`agisim_replay.core.imu_errors.spawn_key`; by default the run's seed and the instance's
  index, so no two instances share their noise),
* ``rate_hz`` (a divisor of the run's grid rate, the highest instance rate: a slower IMU
  integrates the increments of the faster grid over its own interval),
* ``outputs``: the targets that carry it.

Which instances an output carries: the instances that list it in ``outputs``; an output that no
instance lists carries every instance when it holds several (MCAP), the first body-mounted one
when it feeds an autopilot (the SITL bridges, ``ImuSink.imu_mount == "body"``), else the first
gimbal-mounted one (else the first instance).

Without ``[[imu]]`` tables a run has one instance, ``imu`` (the gimbal IMU, today's run), unless
an output feeds an autopilot: then ``payload`` (gimbal, seed stream 0) and ``autopilot`` (body,
at the b_c origin, seed stream 1; the run's preset, or ``autopilot_imu = "body:PRESET"``), and
``autopilot_imu = "gimbal"`` feeds the autopilot the gimbal IMU as before.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import UsageError
from .records import GimbalGeometry
from .tomlfile import check_keys

Array = np.ndarray
MOUNTS = ("gimbal", "body")
INSTANCE_KEYS = ("name", "mount", "preset", "options", "seed", "stream", "rate_hz", "outputs",
                 "l_bcbI_bc", "C_bI_bc")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,31}$")
#: the instance of a run without ``[[imu]]`` tables whose outputs feed no autopilot
DEFAULT_NAME = "imu"


@dataclass(frozen=True)
class ImuInstance:
    """One IMU of the run (see the module docstring). ``outputs`` None: not listed (the
    outputs that no instance lists may still carry it)."""

    name: str
    mount: str = "gimbal"
    preset: str = "paper-table2"
    options: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    stream: int = 0
    rate_hz: float = 200.0
    outputs: tuple[str, ...] | None = None
    l_bcbI_bc: Array = field(default_factory=lambda: np.zeros(3))
    C_bI_bc: Array = field(default_factory=lambda: np.eye(3))

    def body_geometry(self) -> GimbalGeometry:
        """The one-link chain of a body mount: b_c -> b_I at ``l_bcbI_bc`` with ``C_bI_bc``
        (zero joint angles through a chain without lever arms between the joints)."""
        z = np.zeros(3)
        return GimbalGeometry(l_bcgP_bc=self.l_bcbI_bc, l_gPgT_gP=z, l_gTgR_gT=z, l_gRbI_gR=z,
                              C_bI_gR=self.C_bI_bc)

    def mount_key(self) -> tuple[Any, ...]:
        """Instances with equal keys share one kinematic chain (only their errors differ)."""
        if self.mount == "gimbal":
            return ("gimbal",)
        return ("body", tuple(self.l_bcbI_bc.tolist()), tuple(self.C_bI_bc.ravel().tolist()))

    def describe(self) -> dict[str, Any]:
        """Plain description for metadata (JSON-able)."""
        out: dict[str, Any] = {"name": self.name, "mount": self.mount, "preset": self.preset,
                               "seed": self.seed, "stream": self.stream, "rate_hz": self.rate_hz}
        if self.options:
            out["options"] = dict(self.options)
        if self.mount == "body":
            out["l_bcbI_bc"] = self.l_bcbI_bc.tolist()
            out["C_bI_bc"] = self.C_bI_bc.tolist()
        return out


def _vector(value: Any, what: str) -> Array:
    try:
        v = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy()
    except (ValueError, TypeError) as err:
        raise UsageError(f"{what} must be 3 numbers, got {value!r}") from err
    if not np.all(np.isfinite(v)):
        raise UsageError(f"{what} must be finite, got {value!r}")
    return v


def _rotation(value: Any, what: str) -> Array:
    try:
        C = np.asarray(value, dtype=float)
    except (ValueError, TypeError) as err:
        raise UsageError(f"{what} must be a 3x3 rotation matrix, got {value!r}") from err
    if C.shape != (3, 3) or not np.all(np.isfinite(C)) or not np.allclose(C @ C.T, np.eye(3), atol=1e-9) \
            or np.linalg.det(C) < 0:
        raise UsageError(f"{what} must be a 3x3 rotation matrix, got {value!r}")
    return np.ascontiguousarray(C)


def parse_instance(table: dict[str, Any], index: int, run: Any) -> ImuInstance:
    """One ``[[imu]]`` table (defaults from the run's config ``run``); UsageError naming the key."""
    if not isinstance(table, dict):
        raise UsageError(f"[[imu]] entry {index + 1} must be a table, got {table!r}")
    check_keys(table, INSTANCE_KEYS, f"[[imu]] entry {index + 1}")
    name = table.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise UsageError(f"[[imu]] entry {index + 1} needs a name of letters, digits and _ "
                         f"(starting with a letter), got {name!r}")
    where = f"[[imu]] {name!r}"
    mount = table.get("mount", "gimbal")
    if mount not in MOUNTS:
        raise UsageError(f"{where}: mount must be 'gimbal' or 'body', got {mount!r}")
    preset = table.get("preset", run.imu)
    if not isinstance(preset, str):
        raise UsageError(f"{where}: preset must be a preset name, got {preset!r}")
    options = table.get("options", dict(run.imu_options) if "preset" not in table else {})
    if not isinstance(options, dict):
        raise UsageError(f"{where}: options must be a table of IMU error parameters")
    seed = table.get("seed", run.seed)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise UsageError(f"{where}: seed must be a non-negative integer, got {seed!r}")
    stream = table.get("stream", index)
    if not isinstance(stream, int) or isinstance(stream, bool) or stream < 0:
        raise UsageError(f"{where}: stream must be a non-negative integer, got {stream!r}")
    rate = table.get("rate_hz", run.imu_rate_hz)
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not math.isfinite(rate) or rate <= 0:
        raise UsageError(f"{where}: rate_hz must be a positive number, got {rate!r}")
    outputs = table.get("outputs")
    if outputs is not None:
        if isinstance(outputs, str):
            outputs = [outputs]
        if not isinstance(outputs, list) or not all(isinstance(o, str) and o for o in outputs):
            raise UsageError(f"{where}: outputs must be a list of output targets, got {outputs!r}")
        outputs = tuple(outputs)
    if mount == "gimbal" and ("l_bcbI_bc" in table or "C_bI_bc" in table):
        raise UsageError(f"{where}: l_bcbI_bc and C_bI_bc are for mount = 'body' (a gimbal IMU "
                         "sits where [geometry] puts it)")
    lever = _vector(table.get("l_bcbI_bc", [0.0, 0.0, 0.0]), f"{where}: l_bcbI_bc")
    C = _rotation(table.get("C_bI_bc", np.eye(3)), f"{where}: C_bI_bc")
    return ImuInstance(name, mount, preset, dict(options), seed, stream, float(rate), outputs, lever, C)


def default_instances(run: Any, autopilot_outputs: bool) -> list[ImuInstance]:
    """The instances of a run without ``[[imu]]`` tables (see the module docstring)."""
    spec = str(getattr(run, "autopilot_imu", "body") or "body")
    rate = float(run.imu_rate_hz)
    gimbal = ImuInstance(DEFAULT_NAME, "gimbal", run.imu, dict(run.imu_options), run.seed, 0, rate)
    if not autopilot_outputs or spec == "gimbal":
        return [gimbal]
    kind, _, preset = spec.partition(":")
    if kind != "body":
        raise UsageError(f"autopilot_imu must be 'body', 'body:PRESET' or 'gimbal', got {spec!r}")
    options = dict(run.imu_options) if not preset or preset == run.imu else {}
    payload = ImuInstance("payload", "gimbal", run.imu, dict(run.imu_options), run.seed, 0, rate)
    autopilot = ImuInstance("autopilot", "body", preset or run.imu, options, run.seed, 1, rate)
    return [payload, autopilot]


@dataclass
class Plan:
    """The instances of a run and what each output carries.

    instances: every instance defined, in order; carried: output target -> names of the
    instances it carries (its first is its *primary*); grid_rate_hz: the rate of the sample
    grid (the highest instance rate); needs: the sensors (mag, baro, airspeed) the outputs of each
    instance read.
    """

    instances: list[ImuInstance]
    carried: dict[str, list[str]]
    grid_rate_hz: float
    #: instance name -> (output, its ``sensor_needs()``) of the outputs that carry it
    needs: dict[str, list[tuple[str, dict[str, dict[str, Any]]]]] = field(default_factory=dict)

    @property
    def active(self) -> list[ImuInstance]:
        """The instances to compute: those an output carries (all of them for a run without
        outputs, e.g. ``simulate()`` or ``Simulation.chunk_sets()``)."""
        if not self.carried:
            return list(self.instances)
        used = {n for names in self.carried.values() for n in names}
        return [i for i in self.instances if i.name in used]

    def instance(self, name: str) -> ImuInstance:
        return next(i for i in self.instances if i.name == name)


def plan_run(run: Any, sinks: list[Any] | None = None) -> Plan:
    """Resolve the instances of config ``run`` against its outputs ``sinks`` (objects with
    ``target``, ``imu_mount``, ``multi_imu``; None: no outputs, e.g. ``simulate()``)."""
    sinks = list(sinks or [])
    tables = list(getattr(run, "imus", None) or [])
    if tables:
        instances = [parse_instance(t, i, run) for i, t in enumerate(tables)]
    else:
        instances = default_instances(run, any(getattr(s, "imu_mount", "gimbal") == "body" for s in sinks))
    names = [i.name for i in instances]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UsageError(f"[[imu]] names must be unique: {', '.join(dup)} given twice")
    grid = max(i.rate_hz for i in instances)
    for inst in instances:
        ratio = grid / inst.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise UsageError(f"IMU {inst.name!r}: rate_hz {inst.rate_hz:g} must divide the run's highest "
                             f"IMU rate {grid:g} Hz (every instance samples one grid)")
    targets = [s.target for s in sinks]
    for inst in instances:
        for out in inst.outputs or ():
            if out not in targets:
                raise UsageError(f"IMU {inst.name!r} names output {out!r}, which is not an output of the run")
    carried: dict[str, list[str]] = {}
    for s in sinks:
        listed = [i.name for i in instances if i.outputs and s.target in i.outputs]
        if not listed:
            listed = _default_carried(s, instances)
        if len(listed) > 1 and not getattr(s, "multi_imu", False):
            raise UsageError(f"output {s.target} holds one IMU, but {', '.join(listed)} are given to it")
        carried[s.target] = listed
    needs: dict[str, list[tuple[str, dict[str, dict[str, Any]]]]] = {}
    for s in sinks:
        want = s.sensor_needs() if callable(getattr(s, "sensor_needs", None)) else {}
        if want:
            for name in carried[s.target]:
                needs.setdefault(name, []).append((s.target, want))
    return Plan(instances, carried, grid, needs)


def _default_carried(sink: Any, instances: list[ImuInstance]) -> list[str]:
    if getattr(sink, "multi_imu", False):
        return [i.name for i in instances]
    want = getattr(sink, "imu_mount", "gimbal")
    match = [i for i in instances if i.mount == want]
    return [(match or instances)[0].name]


__all__ = ["ImuInstance", "Plan", "plan_run", "parse_instance", "default_instances", "MOUNTS",
           "INSTANCE_KEYS", "DEFAULT_NAME"]
