"""A campaign plan (TOML): a base run config, a matrix of axes, what each run yields.

The plan expands to one :class:`RunSpec` per point of the cartesian product of the matrix
axes (the first axis written varies slowest). Each run's effective config is the ``[base]``
table (checked like a ``--config`` file) with the run's axis values set; its key is the hash
of that config, the outputs and metrics it yields and the package version, so a resumed
campaign recognises the runs it has already done. See docs/campaigns.md for the format.
"""

from __future__ import annotations

import copy
import glob
import hashlib
import itertools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import AgisimError, UsageError
from ..plugins import split_scheme
from ..tomlfile import read_toml

#: RunConfig fields that may be an axis (scalars) and tables whose keys may be axes
SCALAR_AXES = ("source", "imu_rate_hz", "kinematics", "gimbal", "imu", "seed", "start_s", "duration_s", "chunk_s")
TABLE_AXES = ("source_options", "gimbal_options", "geometry", "imu_options", "gnss")
#: the CLI's option names for the tables (``--imu-opt`` ...), accepted in ``[matrix]`` too
TABLE_ALIASES = {"imu_opt": "imu_options", "gimbal_opt": "gimbal_options", "source_opt": "source_options",
                 "gnss_opt": "gnss"}
#: single-run keys that make no sense in a campaign (pacing; outputs are per run: [run] outputs)
NOT_IN_BASE = {"outputs": "per-run outputs go in [run] outputs = [\"npz\", ...]",
               "realtime": "a campaign is never paced", "speed": "a campaign is never paced"}
#: metric name -> its options and their defaults (``[run.<metric>]``); validate takes GnssConfig fields
METRIC_OPTIONS: dict[str, dict[str, Any]] = {
    "stats": {},
    "allan": {},
    "validate": {},
    "compare": {"imu": None, "lowpass_hz": 5.0, "air_height_m": 1.0, "air_speed_mps": 1.0},
}
#: URL schemes a worker downloads before the run (the log is read by the worker, never sent)
URL_SCHEMES = ("http:", "https:")


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: small enough to travel through the scheduler.

    ``axes``: axis name -> the value as the table shows it (a source as the plan wrote it, glob
    expanded); ``config``: the effective run config dict (without outputs), ready for
    ``cli.run_config``; ``outputs``: file suffixes kept per run (".npz"); ``metrics``: metric
    name -> options.
    """

    index: int
    key: str
    axes: dict[str, Any]
    config: dict[str, Any]
    outputs: tuple[str, ...] = ()
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass
class Plan:
    """A parsed plan: its axes (name -> values, in order) and the runs they expand to."""

    path: str
    axes: dict[str, list[Any]]
    runs: list[RunSpec]
    outputs: tuple[str, ...]
    metrics: dict[str, dict[str, Any]]
    base: dict[str, Any]


def load_plan(path: str | os.PathLike[str]) -> Plan:
    """Read ``path`` and expand it; any mistake in the plan is a one-line UsageError."""
    p = Path(path)
    return plan_from_dict(read_toml(p, "plan"), str(p), base_dir=p.resolve().parent)


def plan_from_dict(data: dict[str, Any], origin: str = "<plan>", base_dir: str | os.PathLike[str] = ".") -> Plan:
    """Expand a plan given as a dict (tables ``base``, ``matrix``, ``run``). Relative file
    sources are resolved against ``base_dir`` (the plan's folder)."""
    from ..cli import check_config

    unknown = sorted(set(data) - {"base", "matrix", "run"})
    if unknown:
        raise UsageError(f"unknown table(s) in plan {origin}: {', '.join(unknown)} (known: base, matrix, run)")
    for name in ("base", "matrix", "run"):
        if not isinstance(data.get(name, {}), dict):
            raise UsageError(f"{name} in plan {origin} must be a table ([{name}])")
    base = copy.deepcopy(data.get("base", {}))
    for k in ("out", *NOT_IN_BASE):
        if k in base:
            raise UsageError(f"[base] {k} in plan {origin}: {NOT_IN_BASE.get(k, NOT_IN_BASE['outputs'])}")
    base = check_config(base, f"plan {origin} [base]")
    base.pop("quiet", None)
    base.pop("overwrite", None)
    axes = _axes(data.get("matrix", {}), origin, Path(base_dir))
    if "source" not in axes:
        if not base.get("source"):
            raise UsageError(f"plan {origin} names no source ([base] source or [matrix] source)")
        base["source"] = _resolve_source(str(base["source"]), Path(base_dir), origin)[0][1]
    outputs, metrics = _run_table(data.get("run", {}), origin)
    runs = []
    names = list(axes)
    for index, values in enumerate(itertools.product(*(axes[n] for n in names))):
        cfg = copy.deepcopy(base)
        shown: dict[str, Any] = {}
        for name, (label, value) in zip(names, values, strict=True):
            shown[name] = label
            table, dot, sub = name.partition(".")
            if dot:
                cfg.setdefault(table, {})[sub] = copy.deepcopy(value)
            else:
                cfg[name] = copy.deepcopy(value)
        effective = effective_config(cfg)
        runs.append(RunSpec(index, run_key(effective, outputs, metrics), shown, effective, outputs, metrics))
    keys = [r.key for r in runs]
    if len(set(keys)) != len(keys):
        raise UsageError(f"plan {origin} lists the same run twice (an axis repeats a value)")
    return Plan(origin, {n: [lab for lab, _ in axes[n]] for n in names}, runs, outputs, metrics, base)


def effective_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """Every field of the run's RunConfig (defaults filled in, numbers normalised), checked;
    without outputs (the campaign names them per run)."""
    from ..cli import run_config

    rc = run_config(copy.deepcopy(cfg))
    rc.validate()
    out = rc.to_dict()
    for k in ("outputs", "quiet", "overwrite"):
        out.pop(k)
    return out


def check_runs(plan: Plan) -> None:
    """Build every distinct run setup (gimbal profile, geometry, IMU model, virtual GNSS,
    outputs, metric options) without opening a source, so a mistake in the plan stops the
    campaign before any run; sources are opened by the workers (a bad one fails its run)."""
    from ..cli import run_config
    from ..pipeline import Simulation, make_sinks
    from ..plugins import Segment, TruthSource
    from ..validation import GnssConfig

    class _Unopened(TruthSource):
        def segments(self) -> Any:  # pragma: no cover - never streamed
            return iter(list[Segment]())

    seen: set[str] = set()
    for r in plan.runs:
        shape = {k: v for k, v in r.config.items() if k not in ("seed", "source")}
        sig = json.dumps(shape, sort_keys=True)
        if sig in seen:
            continue
        seen.add(sig)
        cfg = run_config({**r.config, "outputs": [f"run{suffix}" for suffix in r.outputs]})
        try:
            Simulation(cfg, _Unopened(cfg.source, {}))
            make_sinks(cfg)
            if "validate" in r.metrics:
                GnssConfig(**r.metrics["validate"])
        except AgisimError as err:
            raise UsageError(f"plan {plan.path}, run {r.index} ({_axes_text(r.axes)}): {err}") from err
        except (TypeError, ValueError) as err:
            raise UsageError(f"plan {plan.path} [run.validate]: {err}") from err


def _axes_text(axes: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in axes.items())


def run_key(config: dict[str, Any], outputs: tuple[str, ...], metrics: dict[str, dict[str, Any]]) -> str:
    """Key of a run: SHA-256 (first 16 hex digits) of its effective config, outputs, metrics
    and the package version, as canonical JSON."""
    text = json.dumps({"config": config, "outputs": list(outputs), "metrics": metrics, "version": __version__},
                      sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _axes(matrix: dict[str, Any], origin: str, base_dir: Path) -> dict[str, list[tuple[Any, Any]]]:
    """Axis name -> [(label for the table, value for the config), ...]."""
    out: dict[str, list[tuple[Any, Any]]] = {}
    for raw, values in matrix.items():
        name = TABLE_ALIASES.get(raw, raw)
        if name in TABLE_AXES:
            if not isinstance(values, dict) or not values:
                raise UsageError(f"[matrix] {raw} in plan {origin} must be a table of axes ({raw}.KEY = [...])")
            for sub, vals in values.items():
                out[f"{name}.{sub}"] = [(v, v) for v in _list(vals, f"{name}.{sub}", origin)]
            continue
        if name not in SCALAR_AXES:
            known = ", ".join(SCALAR_AXES + tuple(f"{t}.KEY" for t in TABLE_AXES))
            raise UsageError(f"unknown axis {raw!r} in plan {origin} [matrix] (known: {known})")
        if name == "seed" and isinstance(values, dict):
            values = _seed_range(values, origin)
        vals = _list(values, name, origin)
        if name == "source":
            out[name] = [pair for v in vals for pair in _resolve_source(v, base_dir, origin)]
        else:
            out[name] = [(v, v) for v in vals]
    return out


def _list(values: Any, name: str, origin: str) -> list[Any]:
    if not isinstance(values, list) or not values:
        raise UsageError(f"axis {name} in plan {origin} must be a non-empty list of values")
    return values


def _seed_range(spec: dict[str, Any], origin: str) -> list[int]:
    unknown = sorted(set(spec) - {"start", "stop", "step"})
    if unknown or "stop" not in spec:
        raise UsageError(f"seed range in plan {origin} is {{start = A, stop = B[, step = C]}} (B excluded)")
    try:
        seeds = list(range(int(spec.get("start", 0)), int(spec["stop"]), int(spec.get("step", 1))))
    except (TypeError, ValueError) as err:
        raise UsageError(f"seed range in plan {origin}: {err}") from err
    if not seeds:
        raise UsageError(f"seed range in plan {origin} is empty")
    return seeds


def _resolve_source(spec: Any, base_dir: Path, origin: str) -> list[tuple[str, str]]:
    """[(label, spec for the run)]: files resolved against ``base_dir``, globs expanded
    (sorted), schemes (synthetic:, jsbsim:, http(s)://) passed through."""
    if not isinstance(spec, str) or not spec:
        raise UsageError(f"a source in plan {origin} must be a non-empty string, got {spec!r}")
    if split_scheme(spec) is not None:
        return [(spec, spec)]
    path, q, query = spec.partition("?")
    if glob.has_magic(path):
        hits = sorted(glob.glob(str(base_dir / path) if not os.path.isabs(path) else path))
        if not hits:
            raise UsageError(f"source pattern {path!r} in plan {origin} matches no file")
        pairs = []
        for h in hits:
            label = os.path.relpath(h, base_dir) if not os.path.isabs(path) else h
            pairs.append((label + q + query, str(Path(h).resolve()) + q + query))
        return pairs
    full = path if os.path.isabs(path) else str((base_dir / path).resolve())
    return [(spec, full + q + query)]


def _run_table(run: dict[str, Any], origin: str) -> tuple[tuple[str, ...], dict[str, dict[str, Any]]]:
    """([run] outputs as file suffixes, {metric: options})."""
    from ..plugins import SINKS

    metric_names = run.get("metrics", ["stats"])
    unknown = sorted(set(run) - {"outputs", "metrics", *METRIC_OPTIONS})
    if unknown:
        raise UsageError(f"unknown key(s) in plan {origin} [run]: {', '.join(unknown)} "
                         f"(known: outputs, metrics, {', '.join(METRIC_OPTIONS)})")
    raw_outputs = run.get("outputs", [])
    if isinstance(raw_outputs, str):
        raw_outputs = [raw_outputs]
    if not isinstance(raw_outputs, list):
        raise UsageError(f"[run] outputs in plan {origin} must be a list such as [\"npz\", \"csv\"]")
    outputs = []
    for o in raw_outputs:
        suffix = "." + str(o).lstrip(".").lower()
        if suffix not in SINKS:
            files = ", ".join(k.lstrip(".") for k in SINKS if k.startswith("."))
            raise UsageError(f"[run] output {o!r} in plan {origin} is not a file output (known: {files})")
        outputs.append(suffix)
    if isinstance(metric_names, str):
        metric_names = [metric_names]
    if not isinstance(metric_names, list):
        raise UsageError(f"[run] metrics in plan {origin} must be a list such as [\"stats\", \"allan\"]")
    metrics: dict[str, dict[str, Any]] = {}
    for m in metric_names:
        if m not in METRIC_OPTIONS:
            raise UsageError(f"unknown metric {m!r} in plan {origin} (known: {', '.join(METRIC_OPTIONS)})")
        opts = run.get(m, {})
        if not isinstance(opts, dict):
            raise UsageError(f"[run.{m}] in plan {origin} must be a table")
        metrics[m] = {**METRIC_OPTIONS[m], **opts}
        if m != "validate":  # validate takes any GnssConfig field; checked with the configs
            bad = sorted(set(opts) - set(METRIC_OPTIONS[m]))
            if bad:
                raise UsageError(f"unknown option(s) of metric {m} in plan {origin}: {', '.join(bad)} "
                                 f"(known: {', '.join(METRIC_OPTIONS[m]) or 'none'})")
    for m in METRIC_OPTIONS:
        if m in run and m not in metrics:
            raise UsageError(f"plan {origin} has options [run.{m}] but metric {m!r} is not in [run] metrics")
    return tuple(outputs), metrics
