"""Command line: ``agisim-replay SOURCE --out TARGET [...]`` and subcommands.

User errors print one line ``agisim-replay: error: …`` and exit 2 (usage) or 1 (input or
runtime), never a traceback. Ctrl-C finalises the outputs and exits 130; SIGTERM (``kill``,
systemd, a container stop) does the same and exits 143.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import signal
import sys
import threading
import tomllib
from collections.abc import Sequence
from typing import Any, NoReturn

from . import __version__
from .errors import AgisimError, UsageError, did_you_mean

PROG = "agisim-replay"
#: subcommand name -> module under agisim_replay.commands (add_arguments, run)
SUBCOMMANDS = {
    "list": "list_cmd",
    "info": "info",
    "compare": "compare",
    "validate": "validate",
    "allan": "allan",
    "plot": "plot",
    "recover": "recover",
    "campaign": "campaign",
}


class _Parser(argparse.ArgumentParser):
    """argparse that raises UsageError (one line) instead of printing usage and exiting; option
    prefixes are not accepted (``--imu-rat`` is an error, not ``--imu-rate``), and a misspelt
    option gets a "did you mean"."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        if message.startswith("unrecognized arguments:"):
            opts = [t for t in message.split(":", 1)[1].split() if t.startswith("-")]
            if opts:
                message += did_you_mean(opts[0].split("=")[0], self._option_string_actions)
        raise UsageError(message)


def _kv(text: str) -> tuple[str, Any]:
    key, sep, val = text.partition("=")
    if not sep or not key:
        raise UsageError(f"expected KEY=VALUE, got {text!r}")
    return key.strip(), _value(val.strip())


def _value(val: str) -> Any:
    """Parse a CLI value: TOML literal when it is one (numbers, bools, arrays), else a string."""
    try:
        return tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        return val


def _subcommand_module(name: str) -> Any:
    return importlib.import_module(f".commands.{SUBCOMMANDS[name]}", __package__)


def help_epilog() -> str:
    """The part of ``--help`` that teaches: every subcommand, source, output, gimbal profile and
    IMU preset with a short example, built from the registries (plug-ins included)."""
    from .core.imu_presets import PRESETS
    from .plugins import EXAMPLES, listing

    def rows(items: list[tuple[str, str, str]]) -> list[str]:
        w = max([len(k) for k, _, _ in items] + [8])
        out = []
        for key, desc, ex in items:
            out.append(f"  {key:{w}s}  {desc}")
            if ex:
                out.append(f"  {'':{w}s}    e.g. {ex}")
        return out

    lines = [f"subcommands ({PROG} CMD --help for each):"]
    subs = []
    for name in SUBCOMMANDS:
        try:
            mod = _subcommand_module(name)
            doc = (mod.__doc__ or "").strip().splitlines()[0] if mod.__doc__ else ""
            subs.append((name, doc, getattr(mod, "EXAMPLE", f"{PROG} {name} --help")))
        except ImportError:
            subs.append((name, "(not available in this build)", ""))
    lines += rows(subs)
    titles = {"source": "sources (SOURCE)", "output": "outputs (--out TARGET, repeatable)",
              "gimbal": "gimbal profiles (--gimbal PROFILE, --gimbal-opt KEY=VALUE)"}
    table = listing()
    for role, title in titles.items():
        lines += ["", f"{title}:"]
        lines += rows([(k, d, EXAMPLES.get((role, k), "")) for r, k, d in table if r == role])
    lines += ["", f"IMU presets (--imu PRESET; {PROG} list imu PRESET prints every parameter):"]
    lines += rows([(k, p.source.split(" (")[0], "") for k, p in PRESETS.items()])
    lines += ["", "examples:",
              f"  {PROG} synthetic:turn --out demo.csv          # 60 s analytic climbing turn, CSV",
              f"  {PROG} samples/c310_paper.tlog --out sim.mcap # replay the bundled log, open in Foxglove",
              f"  {PROG} plot demo.csv                          # look at a run",
              f"  {PROG} list imu tactical                      # a preset's numbers, SI and datasheet units"]
    return "\n".join(lines)


def build_parser(teach: bool = True) -> argparse.ArgumentParser:
    """The main parser; ``teach=False`` leaves out the epilog (built only when help is asked)."""
    p = _Parser(prog=PROG, description="Simulate a gimbal-mounted IMU from a flight log or a live FDM.",
                epilog=help_epilog() if teach else f"{PROG} --help lists every subcommand, source, output, "
                "profile and preset with examples.")
    p.add_argument("source", nargs="?", help="truth source: synthetic:turn, flight.tlog, log.bin, log.ulg, truth.csv, jsbsim:c310-paper")
    p.add_argument("--out", "-o", action="append", dest="outputs", metavar="TARGET",
                   help="output (repeatable): sim.csv, sim.npz, sim.mcap, null:, mavlink+udpout://HOST:PORT, can:virtual:bus0, sitl+ardupilot://127.0.0.1:9002 ...")
    p.add_argument("--config", metavar="FILE.toml", help="TOML config; command-line options override it")
    p.add_argument("--imu-rate", type=float, dest="imu_rate_hz", metavar="HZ", help="IMU sample rate (default 200)")
    p.add_argument("--kinematics", choices=["exact", "paper"], help="exact (default) or paper (eqs 1-16 as written)")
    p.add_argument("--gimbal", metavar="PROFILE", help="sine (default), fixed:PAN,TILT,ROLL (deg), off, source")
    p.add_argument("--imu", metavar="PRESET", help="IMU error preset: paper-table2 (default), consumer-mems, tactical, navigation, none")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--start", type=float, dest="start_s", metavar="S", help="skip the first S seconds of the stream")
    p.add_argument("--duration", type=float, dest="duration_s", metavar="S", help="simulate at most S seconds")
    p.add_argument("--chunk", type=float, dest="chunk_s", metavar="S", help="chunk length in seconds (default 20)")
    p.add_argument("--overwrite", action="store_true", default=None, help="replace existing output files")
    p.add_argument("--quiet", "-q", action="store_true", default=None, help="no progress bar or notes")
    p.add_argument("--realtime", action="store_true", default=None, help="pace the stream to wall-clock time")
    p.add_argument("--speed", type=float, metavar="X", help="pace the stream at X times real time")
    p.add_argument("--lead-in", type=float, dest="lead_in_s", metavar="S",
                   help="hold the first state S seconds before the flight (default 30 with a SITL bridge, else 0)")
    p.add_argument("--autopilot-imu", dest="autopilot_imu", metavar="SPEC",
                   help="IMU a SITL bridge gets: body (default: its own, airframe-fixed), body:PRESET, or gimbal")
    g = p.add_argument_group("source options")
    g.add_argument("--truth", choices=["nav", "sim"], help="log truth: navigation solution (default) or simulator state (SITL logs)")
    g.add_argument("--max-gap", type=float, dest="max_gap_s", metavar="S", help="longest gap inside a segment (default 1 s)")
    g.add_argument("--strict", action="store_true", default=None, help="a gap or time jump is an error instead of a split")
    g.add_argument("--smoothing", type=float, metavar="HZ", help="low-pass of logged velocity (Hz)")
    g.add_argument("--thrust-axis", dest="thrust_axis", choices=["auto", "on", "off"],
                   help="log replay: above the velocity's low-pass a multirotor's acceleration follows its thrust "
                        "axis (auto: when the log's vehicle type is a multirotor; the default)")
    g.add_argument("--origin", metavar="LAT,LON,ALT",
                   help="geodetic origin (deg, deg, m AMSL) of a log whose position is local only (no GPS)")
    g.add_argument("--jsbsim-root", metavar="DIR", help="JSBSim root with user aircraft/scripts")
    g.add_argument("--source-opt", action="append", default=[], metavar="KEY=VALUE", help="any source option")
    o = p.add_argument_group("model and output options")
    o.add_argument("--gimbal-opt", action="append", default=[], metavar="KEY=VALUE", help="gimbal profile option, e.g. pan_amp_rad=0.5")
    o.add_argument("--geometry", action="append", default=[], metavar="KEY=VALUE", help="gimbal geometry, e.g. l_gPgT_gP=[0,0,0.1]")
    o.add_argument("--imu-opt", action="append", default=[], metavar="KEY=VALUE", help="IMU error parameter override, e.g. gyro_arw=1e-5")
    o.add_argument("--gnss", action="store_true", default=None, help="add the virtual GNSS (paper Fig. 2) to the outputs")
    o.add_argument("--gnss-opt", action="append", default=[], metavar="KEY=VALUE", help="virtual GNSS option, e.g. rate_hz=5, model=white")
    o.add_argument("--vibration", metavar="SPEC",
                   help="airframe vibration: none (default), fit (fit this log's residual), psd:FILE.csv, model:FILE.toml")
    o.add_argument("--front-end", dest="front_end", metavar="NAME",
                   help="sensor front end: none (default: ideal interval averages), icm-42688-p, bmi088")
    o.add_argument("--front-end-mode", dest="front_end_mode", choices=["integrate", "sample"],
                   help="how the host reads the front end: integrate (default, PX4 sensor_combined) or sample")
    o.add_argument("--front-end-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="front-end preset option, e.g. odr_hz=2000, ui_bw_div=8, gyro_bandwidth=2")
    o.add_argument("--mcap-profile", choices=["ros2", "foxglove"], help="MCAP message profile (default ros2)")
    o.add_argument("--sink-opt", action="append", default=[], metavar="SECTION.KEY=VALUE", help="output option, e.g. mcap.compression=lz4")
    p.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    return p


_TOP_KEYS = {f for f in ("source", "outputs", "imu_rate_hz", "kinematics", "gimbal", "imu", "seed", "start_s",
                         "duration_s", "chunk_s", "overwrite", "quiet", "realtime", "speed", "source_options",
                         "gimbal_options", "geometry", "imu_options", "sink_options", "gnss", "lead_in_s",
                         "autopilot_imu", "imus", "sensors", "vibration", "front_end", "front_end_mode",
                         "front_end_options")}


def load_config_file(path: str) -> dict[str, Any]:
    """Read and check a TOML config: unknown keys are a UsageError."""
    from .tomlfile import read_toml

    return check_config(read_toml(path, "config file"), path)


def check_config(data: dict[str, Any], origin: str) -> dict[str, Any]:
    """Check the keys of a run config table (a --config file, a campaign plan's ``[base]``)
    named ``origin`` in messages; ``out`` is accepted for ``outputs``. Returns ``data``."""
    if "out" in data:
        data["outputs"] = data.pop("out")
    if isinstance(data.get("imu"), list):  # [[imu]] tables: IMU instances (agisim_replay.instances)
        data["imus"] = data.pop("imu")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise UsageError(f"unknown config key(s) in {origin}: {', '.join(unknown)}")
    for table in ("source_options", "gimbal_options", "geometry", "imu_options", "sink_options", "gnss", "sensors",
                  "front_end_options"):
        if table in data and not isinstance(data[table], dict):
            raise UsageError(f"config key {table} in {origin} must be a table")
    if isinstance(data.get("outputs"), str):
        data["outputs"] = [data["outputs"]]
    return data


def config_from_args(args: argparse.Namespace) -> Any:
    """RunConfig from the config file (if any) overridden by the command-line options."""
    data: dict[str, Any] = load_config_file(args.config) if args.config else {}
    for name in ("source", "outputs", "imu_rate_hz", "kinematics", "gimbal", "imu", "seed", "start_s",
                 "duration_s", "chunk_s", "overwrite", "quiet", "realtime", "speed", "lead_in_s", "autopilot_imu",
                 "vibration", "front_end", "front_end_mode"):
        v = getattr(args, name)
        if v is not None:
            data[name] = v
    src = dict(data.get("source_options", {}))
    for name in ("truth", "max_gap_s", "strict", "smoothing", "jsbsim_root", "origin", "thrust_axis"):
        v = getattr(args, name)
        if v is not None:
            src[name] = v
    src.update(dict(_kv(x) for x in args.source_opt))
    data["source_options"] = src
    data["gimbal_options"] = {**data.get("gimbal_options", {}), **dict(_kv(x) for x in args.gimbal_opt)}
    data["geometry"] = {**data.get("geometry", {}), **dict(_kv(x) for x in args.geometry)}
    data["imu_options"] = {**data.get("imu_options", {}), **dict(_kv(x) for x in args.imu_opt)}
    if args.front_end_opt or "front_end_options" in data:
        data["front_end_options"] = {**data.get("front_end_options", {}), **dict(_kv(x) for x in args.front_end_opt)}
    gnss = {**data.get("gnss", {}), **dict(_kv(x) for x in args.gnss_opt)}
    if args.gnss or (args.gnss_opt and "enabled" not in gnss):
        gnss["enabled"] = True
    data["gnss"] = gnss
    sinks: dict[str, dict[str, Any]] = {k: dict(v) for k, v in data.get("sink_options", {}).items()}
    if args.mcap_profile:
        sinks.setdefault("mcap", {})["profile"] = args.mcap_profile
    for item in args.sink_opt:
        key, val = _kv(item)
        section, dot, sub = key.partition(".")
        if not dot or not sub:
            raise UsageError(f"--sink-opt needs SECTION.KEY=VALUE, got {item!r}")
        sinks.setdefault(section, {})[sub] = val
    data["sink_options"] = sinks
    if not data.get("source"):
        raise UsageError("no source given (e.g. agisim-replay synthetic:turn --out demo.csv)")
    if not data.get("outputs") and not any(isinstance(t, dict) and t.get("outputs") for t in data.get("imus", [])):
        raise UsageError("no output given (use --out TARGET)")
    return run_config(data)


def run_config(data: dict[str, Any]) -> Any:
    """RunConfig from a checked config dict (see :func:`check_config`)."""
    from .pipeline import RunConfig

    try:
        cfg = RunConfig(**data)
    except TypeError as err:
        raise UsageError(f"bad configuration: {err}") from err
    for name in ("imu_rate_hz", "chunk_s"):
        if isinstance(getattr(cfg, name), int):
            setattr(cfg, name, float(getattr(cfg, name)))
    return cfg


def _run_main(argv: Sequence[str]) -> int:
    from .pipeline import run
    from .progress import Progress

    args = build_parser(teach=bool({"-h", "--help"} & set(argv))).parse_args(list(argv))
    cfg = config_from_args(args)
    progress = None if cfg.quiet else Progress.for_terminal(sys.stderr)
    try:
        summary = run(cfg, progress=progress)
    finally:
        if progress is not None:
            progress.finish()
    if not cfg.quiet:
        for msg in summary["messages"]:
            print(f"{PROG}: {msg}", file=sys.stderr)
    return 0


def _run_subcommand(name: str, argv: Sequence[str]) -> int:
    try:
        mod = _subcommand_module(name)
    except ModuleNotFoundError as err:
        if err.name and err.name.endswith(SUBCOMMANDS[name]):
            raise UsageError(f"subcommand {name!r} is not available in this build") from err
        raise
    parser = _Parser(prog=f"{PROG} {name}", description=(mod.__doc__ or "").strip() or None)
    mod.add_arguments(parser)
    args = parser.parse_args(list(argv))
    return int(mod.run(args) or 0)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that the run finalises its outputs as on Ctrl-C."""


def _terminate_like_interrupt(signum: int, frame: Any) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second TERM must not cut the finalising short
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``agisim-replay`` and ``python -m agisim_replay``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate_like_interrupt)
        try:
            return _main(argv)
        finally:
            signal.signal(signal.SIGTERM, previous)
    return _main(argv)


def _main(argv: list[str]) -> int:
    logging.basicConfig(format=f"{PROG}: %(message)s", level=logging.INFO if "--quiet" not in argv and "-q" not in argv else logging.WARNING)
    try:
        if argv and argv[0] in SUBCOMMANDS:
            return _run_subcommand(argv[0], argv[1:])
        if argv and re.fullmatch(r"[a-z][a-z_-]*", argv[0]) and len(argv) > 1 and not os.path.exists(argv[0]):
            raise UsageError(f"{argv[0]!r} is not a subcommand{did_you_mean(argv[0], SUBCOMMANDS)} (subcommands: "
                             f"{', '.join(SUBCOMMANDS)}); to simulate, start with the source: "
                             f"{PROG} SOURCE --out TARGET, e.g. {PROG} {argv[1]} --out run.csv")
        return _run_main(argv)
    except AgisimError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt as err:
        what = "terminated" if isinstance(err, Terminated) else "interrupted"
        kept = getattr(err, "agisim_kept", "outputs were finalised with what was written")
        print(f"{PROG}: {what}; {kept}", file=sys.stderr)
        return 143 if isinstance(err, Terminated) else 130
    except BrokenPipeError:
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
