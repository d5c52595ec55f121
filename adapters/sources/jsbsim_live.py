"""Live JSBSim flight as a platform truth source (``jsbsim:`` scheme).

Specs::

    jsbsim:c310                      any aircraft of the JSBSim root, flown from query ICs
    jsbsim:c310?h=1500&speed=70      ... airborne, trimmed straight and level (default)
    jsbsim:c310?ground=1             ... at rest on the runway (ground trim)
    jsbsim:scripts/c3104.xml         a script of the JSBSim root, or a path to the user's own
    jsbsim:c310-paper                the paper's take-off, climb, cruise and strong turn

Query options: ``duration`` (s), ``lat``/``lon`` (deg, geodetic), ``h`` (m above the WGS84
ellipsoid) or ``agl`` (m), ``speed`` (m/s true airspeed), ``heading``/``pitch``/``roll``
(deg), ``ground`` (0/1), ``trim`` (``auto``/``full``/``ground``/``none``), ``init`` (an
initial-conditions file of the aircraft), ``fdm_ratio`` (FDM steps per IMU sample),
``t0`` (epoch, Unix s), ``sensors`` (0/1: keep JSBSim's own accelerometer and gyro
readings for cross-checks), ``max_g`` (impact detection, default 50 g), and the c310-paper
parameters ``turn_start``, ``turn_end``, ``bank``, ``roll_s``. Options dict: ``imu_rate_hz`` (default 200), ``jsbsim_root``,
``chunk_s`` (default 1 s), ``strict`` (raise instead of stopping cleanly on a crash or NaN).

Frames: JSBSim's planet is the WGS84 ellipsoid (its "sea level" is the ellipsoid, it has no
geoid), so its geodetic heights are ellipsoidal; positions are read in ECEF directly
(``position/ecef-*-ft``, the centre of gravity). The body frame is JSBSim's (x forward,
y right, z down: FRD) and ``get_Tec2b()`` gives C_e_b exactly. Rates: ``velocities/p,q,r``
are w.r.t. the earth (ω_eb_b), ``accelerations/pdot,...`` their derivatives;
``accelerations/udot,...`` is the body-frame derivative of the body velocity, so
``a_e = C_b_e (uvw_dot + ω_eb_b × uvw)``. The FDM runs at an integer multiple of the IMU
rate; its state at each IMU instant is a knot of a piecewise quintic Hermite
(``jsbsim_hermite``); nothing is resampled.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import shutil
import sys
import tempfile
import warnings
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl
from xml.etree import ElementTree

import numpy as np

from agisim_replay.errors import PluginError, SourceError, UsageError
from agisim_replay.plugins import Segment, TruthSource

from .jsbsim_hermite import HermitePiece, _skew_cross

log = logging.getLogger("agisim_replay.jsbsim")

FT = 0.3048  # m per ft (exact)
G0_FT = 32.174  # JSBSim's standard gravity, ft/s² (9.80665 m/s²) used for Nx, Ny, Nz
OMEGA_IE = 7.292115e-5  # rad/s, WGS84 earth rate (JSBSim's planet uses the same)

_QUERY_KEYS = {
    "duration", "lat", "lon", "h", "agl", "speed", "heading", "pitch", "roll", "ground",
    "trim", "init", "fdm_ratio", "t0", "sensors", "max_g", "turn_start", "turn_end", "bank", "roll_s",
}
_PAPER_KEYS = {"turn_start", "turn_end", "bank", "roll_s"}
_COMMON_KEYS = {"duration", "fdm_ratio", "t0", "sensors", "max_g"}
_TRIM_MODES = {"longitudinal": 0, "full": 1, "ground": 2}

# Per-step reads (feet, seconds, radians): the state every knot needs.
_STATE_PROPS = (
    "position/ecef-x-ft", "position/ecef-y-ft", "position/ecef-z-ft",
    "velocities/u-fps", "velocities/v-fps", "velocities/w-fps",
    "accelerations/udot-ft_sec2", "accelerations/vdot-ft_sec2", "accelerations/wdot-ft_sec2",
    "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
    "accelerations/pdot-rad_sec2", "accelerations/qdot-rad_sec2", "accelerations/rdot-rad_sec2",
    "position/h-agl-ft",
)
# JSBSim's own sensors for cross-checks. Nx, Ny, Nz are computed by FGAuxiliary from the
# forces of the *previous* frame, so the values read after step k+1 belong to state k.
_SENSOR_PROPS = (
    "accelerations/Nx", "accelerations/Ny", "accelerations/Nz",
    "velocities/pi-rad_sec", "velocities/qi-rad_sec", "velocities/ri-rad_sec",
)


def _import_jsbsim() -> Any:
    try:
        import jsbsim
    except ModuleNotFoundError as err:
        raise PluginError("the jsbsim: source needs the 'jsbsim' package (pip install jsbsim)") \
            from err
    return jsbsim


def _flush_c_stdout() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - no C runtime symbols
        pass


_BRIDGE: Any = None


def _log_bridge() -> Any:
    """A JSBSim logger (jsbsim >= 1.3) that hands JSBSim's messages to Python logging:
    errors -> warning, warnings -> info, the rest (banner, script ``<notify>``) -> debug."""
    global _BRIDGE
    if _BRIDGE is not None:
        return _BRIDGE
    import jsbsim

    base = getattr(jsbsim, "FGLogger", None)
    if base is None or not hasattr(jsbsim, "set_logger"):
        return None

    class _Bridge(base):  # type: ignore[misc, valid-type]
        def __init__(self) -> None:
            super().__init__()
            self._parts: list[str] = []
            self._level = 0

        def set_level(self, level: Any) -> None:
            self._level = int(level)
            self._parts = []

        def file_location(self, filename: str, line: int) -> None:
            self._parts.append(f"{filename}:{line}: ")

        def message(self, message: str) -> None:
            self._parts.append(message)

        def format(self, format: Any) -> None:  # noqa: A002 - jsbsim's signature
            pass

        def flush(self) -> None:
            text = "".join(self._parts).strip()
            self._parts = []
            if text:
                # LogLevel: BULK 0, DEBUG 1, INFO 2, WARN 3, ERROR 4, FATAL 5, STDOUT 6
                lvl = {3: logging.INFO, 4: logging.WARNING, 5: logging.WARNING}.get(
                    self._level, logging.DEBUG)
                log.log(lvl, "JSBSim: %s", text)

    _BRIDGE = _Bridge()
    return _BRIDGE


@contextlib.contextmanager
def _quiet_stdout(enabled: bool = True) -> Iterator[None]:
    """Keep JSBSim off stdout: its logger goes to Python logging, and whatever still writes
    to fd 1 (C++ ``std::cout`` of older versions) goes to /dev/null."""
    if not enabled:
        yield
        return
    bridge = _log_bridge()
    previous = None
    if bridge is not None:
        import jsbsim

        previous = jsbsim.get_logger()
        jsbsim.set_logger(bridge)
    try:
        with _fd1_to_devnull():
            yield
    finally:
        if previous is not None:
            import jsbsim

            jsbsim.set_logger(previous)


@contextlib.contextmanager
def _fd1_to_devnull() -> Iterator[None]:
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no fd 1 (embedded use): nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        _flush_c_stdout()  # std::cout goes through C stdio's buffer: empty it into /dev/null
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    body = spec[len("jsbsim:"):] if spec.startswith("jsbsim:") else spec
    target, _, query = body.partition("?")
    params = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=False))
    unknown = sorted(set(params) - _QUERY_KEYS)
    if unknown:
        raise UsageError(
            f"unknown jsbsim: option(s) {', '.join(unknown)} (known: {', '.join(sorted(_QUERY_KEYS))})"
        )
    if not target:
        raise UsageError("jsbsim: needs an aircraft, a script or c310-paper (jsbsim:c310)")
    return target, params


def _only(params: dict[str, str], allowed: set[str], what: str) -> None:
    extra = sorted(set(params) - allowed)
    if extra:
        raise UsageError(f"jsbsim: option(s) {', '.join(extra)} do not apply to {what}")


def _num(params: dict[str, str], key: str, default: float | None = None) -> float | None:
    if key not in params:
        return default
    try:
        val = float(params[key])
    except ValueError as err:
        raise UsageError(f"jsbsim: option {key}={params[key]!r} is not a number") from err
    if not math.isfinite(val):
        raise UsageError(f"jsbsim: option {key} must be finite")
    return val


def _flag(params: dict[str, str], key: str) -> bool:
    val = params.get(key, "0").lower()
    if val in ("1", "true", "yes", "on", ""):
        return True
    if val in ("0", "false", "no", "off"):
        return False
    raise UsageError(f"jsbsim: option {key}={params[key]!r} is not a boolean")


class JsbsimFlight:
    """One JSBSim FDM stepping at a fixed rate, read into arrays chunk by chunk.

    ``step_rows(n)`` steps n times and returns JSBSim's raw readings after each step
    (``rows_to_knots`` turns them into SI ECEF states). Times are ``k / fdm_rate_hz`` for
    the integer step index k.
    """

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        jsbsim = _import_jsbsim()
        target, params = _parse_spec(spec)
        self.target = target
        self.params = params
        imu_rate = float(options.get("imu_rate_hz") or 200.0)
        if not imu_rate > 0:
            raise UsageError(f"imu_rate_hz must be positive, got {imu_rate}")
        ratio = _num(params, "fdm_ratio")
        if ratio is None:
            ratio = max(1, math.ceil(120.0 / imu_rate - 1e-9))  # JSBSim needs >= ~120 Hz
        if ratio < 1 or ratio != int(ratio):
            raise UsageError(f"jsbsim: fdm_ratio must be a positive integer, got {ratio}")
        self.ratio = int(ratio)
        self.imu_rate_hz = imu_rate
        self.fdm_rate_hz = imu_rate * self.ratio
        self.record_sensors = _flag(params, "sensors")
        self.max_g = float(_num(params, "max_g", 50.0))  # type: ignore[arg-type]
        if not self.max_g > 0:
            raise UsageError("jsbsim: max_g must be positive")
        self.strict = bool(options.get("strict", False))
        self.scenario: Any = None
        self.trim_failed = False
        self.trim_mode = "none"  # the trim that was used ("full", "longitudinal", "ground", "none")
        self.trim_note: str | None = None  # why the start is not straight and level, if it is not
        self.stop_reason: str | None = None
        self.k = 0  # index of the current state

        pkg_root = Path(jsbsim.get_default_root_dir())
        user_root = options.get("jsbsim_root")
        root = Path(user_root).expanduser() if user_root else pkg_root
        if user_root and not root.is_dir():
            raise SourceError(f"jsbsim_root {str(root)!r} is not a directory")
        self.root = root
        with _quiet_stdout():
            fdm = jsbsim.FGFDMExec(str(root))
        fdm.set_debug_level(0)
        # JSBSim's own <output> directives (CSV logs, sockets) of aircraft and scripts: off,
        # and their files go to a private directory removed on close, never the cwd
        self._outdir = tempfile.mkdtemp(prefix="agisim-jsbsim-")
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._outdir, True)
        fdm.set_output_path(self._outdir)
        for sub, setter in (("engine", fdm.set_engine_path), ("systems", fdm.set_systems_path)):
            if not (root / sub).is_dir():
                setter(str(pkg_root / sub))
        self.fdm = fdm
        dt = 1.0 / self.fdm_rate_hz

        duration = _num(params, "duration", options.get("duration_s"))
        if target == "c310-paper":
            from .jsbsim_c310_paper import DEFAULTS, SCRIPT, C310Paper

            _only(params, _COMMON_KEYS | set(DEFAULTS), "jsbsim:c310-paper")
            scen_params = {k: float(_num(params, k)) for k in params if k in DEFAULTS}  # type: ignore[arg-type]
            self.scenario = C310Paper(scen_params)
            self.kind, self.name = "scenario", "c310-paper"
            self._load_script(str(pkg_root / SCRIPT), dt)
            self.scenario.setup(fdm)
            self._run_ic()
            with _quiet_stdout():
                self.scenario.after_ic(fdm)
            if duration is None:
                duration = self.scenario.duration_s
        elif target.lower().endswith(".xml"):
            _only(params, _QUERY_KEYS - _PAPER_KEYS, "a jsbsim: script")
            script = self._resolve_script(target)
            self.kind, self.name = "script", str(script)
            self._load_script(str(script), dt)
            self._set_ics(params, airborne_default=False)
            self._run_ic()
            self._trim(params, default="none")
            if duration is None:
                duration = self._script_end(script)
        else:
            self.kind, self.name = "aircraft", target
            _only(params, _QUERY_KEYS - _PAPER_KEYS, "a jsbsim: aircraft")
            self._load_aircraft(target)
            fdm.set_dt(dt)
            self._set_ics(params, airborne_default=True)
            on_ground = _flag(params, "ground")
            if not on_ground:
                self._gear_up()
            self._run_ic()
            # airborne: cruise propeller setting; ground: take-off setting at idle
            self._engines_running(throttle=0.0 if on_ground else 0.6,
                                  advance=1.0 if on_ground else 0.0)
            self._run_ic()  # back to the ICs, engines kept running
            self._trim(params, default="ground" if on_ground else "full")
            if not on_ground and not options.get("_trim_probe") and self.trim_mode != "none":
                self._check_trim(spec, options)
            if duration is None:
                duration = 60.0
        fdm.disable_output()
        if not duration > 0:
            raise UsageError(f"jsbsim: duration must be positive, got {duration}")
        self.duration_s = float(duration)
        self.n_steps = int(round(self.duration_s * self.fdm_rate_hz / self.ratio)) * self.ratio

        pm = fdm.get_property_manager()
        self._getters = [pm.get_node(p).get_double_value for p in _STATE_PROPS]
        self._sensor_getters = [pm.get_node(p).get_double_value for p in _SENSOR_PROPS]
        self._tec2b = fdm.get_propagate().get_Tec2b
        self._first = self._read()
        if not np.isfinite(self._first).all():
            raise SourceError(f"JSBSim's initial state of {spec!r} is not finite (bad ICs?)")
        #: with ``sensors=1``: JSBSim's readings after 0, 1, 2, ... steps, chunk by chunk
        #: (columns Nx, Ny, Nz, pi, qi, ri; see ``sensor_truth``)
        self.sensors: list[np.ndarray] = []
        if self.record_sensors:
            self.sensors.append(np.array([[g() for g in self._sensor_getters]]))

    # ------------------------------------------------------------ set-up helpers
    def _resolve_script(self, target: str) -> Path:
        cand = [Path(target).expanduser()]
        if not cand[0].is_absolute():
            cand += [self.root / target, self.root / "scripts" / target]
        for c in cand:
            if c.is_file():
                return c.resolve()
        raise SourceError(
            f"JSBSim script {target!r} not found (looked in the current directory, "
            f"{self.root} and {self.root / 'scripts'})"
        )

    def _load_script(self, path: str, dt: float) -> None:
        try:
            with _quiet_stdout():
                ok = self.fdm.load_script(path, dt)
        except Exception as err:  # jsbsim raises BaseError/RuntimeError subclasses
            raise SourceError(f"JSBSim could not load script {path}: {err}") from err
        if not ok:
            raise SourceError(f"JSBSim could not load script {path} (bad XML or aircraft)")

    def _load_aircraft(self, name: str) -> None:
        ac_dir = self.root / "aircraft"
        if not (ac_dir / name / f"{name}.xml").is_file():
            known = sorted(p.name for p in ac_dir.iterdir() if (p / f"{p.name}.xml").is_file()) \
                if ac_dir.is_dir() else []
            shown = ", ".join(known[:12]) + (", ..." if len(known) > 12 else "")
            raise SourceError(f"no JSBSim aircraft {name!r} in {ac_dir} (known: {shown})")
        try:
            with _quiet_stdout():
                ok = self.fdm.load_model(name)
        except Exception as err:
            raise SourceError(f"JSBSim could not load aircraft {name!r}: {err}") from err
        if not ok:
            raise SourceError(f"JSBSim could not load aircraft {name!r}")

    def _set_ics(self, params: dict[str, str], airborne_default: bool) -> None:
        fdm = self.fdm
        if "init" in params:
            try:
                with _quiet_stdout():
                    ok = fdm.load_ic(params["init"], True)
            except Exception as err:
                raise SourceError(f"JSBSim could not load ICs {params['init']!r}: {err}") from err
            if not ok:
                raise SourceError(f"JSBSim could not load ICs {params['init']!r}")
        elif airborne_default:
            # defaults: Ellington Field (the package's c310 home), 1000 m, 60 m/s, north
            fdm["ic/lat-geod-deg"] = 29.594656
            fdm["ic/long-gc-deg"] = -95.163847
            fdm["ic/terrain-elevation-ft"] = 26.0
            if _flag(params, "ground"):
                fdm["ic/h-agl-ft"] = 3.0
                fdm["ic/vt-fps"] = 0.0
            else:
                fdm["ic/h-sl-ft"] = 1000.0 / FT
                fdm["ic/vt-fps"] = 60.0 / FT
        for key, prop, scale in (
            ("lat", "ic/lat-geod-deg", 1.0), ("lon", "ic/long-gc-deg", 1.0),
            ("h", "ic/h-sl-ft", 1 / FT), ("agl", "ic/h-agl-ft", 1 / FT),
            ("speed", "ic/vt-fps", 1 / FT), ("heading", "ic/psi-true-deg", 1.0),
            ("pitch", "ic/theta-deg", 1.0), ("roll", "ic/phi-deg", 1.0),
        ):
            val = _num(params, key)
            if val is not None:
                fdm[prop] = val * scale

    def _run_ic(self) -> None:
        try:
            with _quiet_stdout():
                ok = self.fdm.run_ic()
        except Exception as err:
            raise SourceError(f"JSBSim initialisation failed: {err}") from err
        if not ok:
            raise SourceError("JSBSim initialisation failed")

    def _gear_up(self) -> None:
        pm = self.fdm.get_property_manager()
        for prop in ("gear/gear-cmd-norm", "gear/gear-pos-norm"):
            if pm.hasNode(prop):
                self.fdm[prop] = 0.0

    def _engines_running(self, throttle: float, advance: float) -> None:
        """All engines running, mixture rich; ``throttle`` and propeller ``advance`` 0..1.

        A few FDM steps let the engines reach their running state before a trim (the trim
        re-initialises the aircraft from the ICs, so they do not move the start).
        """
        fdm = self.fdm
        pm = fdm.get_property_manager()
        prop = fdm.get_propulsion()
        n = prop.get_num_engines()
        for i in range(n):
            for name, val in (("mixture-cmd-norm", 1.0), ("advance-cmd-norm", advance),
                              ("throttle-cmd-norm", throttle)):
                if pm.hasNode(f"fcs/{name}[{i}]"):
                    fdm[f"fcs/{name}[{i}]"] = val
        if pm.hasNode("propulsion/magneto_cmd"):
            fdm["propulsion/magneto_cmd"] = 3
        if n:
            prop.init_running(-1)
            with _quiet_stdout():
                for _ in range(20):
                    fdm.run()

    def _trim(self, params: dict[str, str], default: str) -> None:
        """JSBSim trim. An airborne full trim that does not converge is retried as a longitudinal
        trim; ``trim=auto`` then falls back to an untrimmed start (with a warning), an explicit
        trim is an error."""
        asked = params.get("trim", "auto").lower()
        mode = default if asked == "auto" else asked
        if mode == "none":
            return
        if mode not in _TRIM_MODES:
            raise UsageError(f"jsbsim: trim={asked!r} (use auto, full, ground or none)")
        tries = [mode] + (["longitudinal"] if mode == "full" else [])
        errors = []
        for m in tries:
            try:
                with _quiet_stdout():
                    self.fdm.do_trim(_TRIM_MODES[m])
                self.trim_mode = m
                return
            except Exception as err:  # jsbsim raises TrimFailureError / RuntimeError
                errors.append(f"{m}: {err}")
        why = "; ".join(errors)
        if asked == "auto":
            log.warning("jsbsim: no trim of %s converged (%s); starting untrimmed: the aircraft will not fly "
                        "straight and level", self.target, why)
            self.trim_failed = True
            self.trim_note = f"no trim converged ({why}); untrimmed start"
            return
        raise SourceError(f"JSBSim {mode} trim of {self.target} failed ({why}); try other h/speed, or trim=none")

    #: a trimmed start holds when, over its first PROBE_S seconds, it climbs or sinks at most
    #: PROBE_CLIMB_MPS on average and its airspeed changes by at most PROBE_DV_MPS: an aircraft
    #: in trim stays there for much longer (a phugoid takes ~40 s to build from rounding), one
    #: whose engine was not at the trim's steady state leaves it within seconds
    PROBE_S, PROBE_CLIMB_MPS, PROBE_DV_MPS = 10.0, 0.5, 1.0

    def _check_trim(self, spec: str, options: dict[str, Any]) -> None:
        """Fly the same start for PROBE_S seconds in a second FDM and say whether the trim holds.

        JSBSim's trim can report success with the engines away from their steady state (its
        propeller/engine steady-state search does not converge for every condition), and the
        aircraft then leaves level flight at once; the probe catches that before the stream
        starts. ``trim=auto``: a warning (and the run's summary says so); an explicit trim: error.
        """
        probe = JsbsimFlight(spec, {**options, "_trim_probe": True})
        try:
            fdm = probe.fdm
            h0, v0 = fdm["position/h-sl-ft"] * FT, fdm["velocities/vt-fps"] * FT
            probe.step_rows(int(round(self.PROBE_S * probe.fdm_rate_hz)))
            climb = (fdm["position/h-sl-ft"] * FT - h0) / self.PROBE_S
            dv = fdm["velocities/vt-fps"] * FT - v0
        finally:
            probe.close()
        if abs(climb) <= self.PROBE_CLIMB_MPS and abs(dv) <= self.PROBE_DV_MPS:
            return
        msg = (f"the {self.trim_mode} trim of {self.target} does not hold: over the first {self.PROBE_S:g} s it "
               f"{'climbs' if climb > 0 else 'sinks'} {abs(climb):.2f} m/s and its airspeed changes by {dv:+.2f} m/s "
               "(JSBSim's engine steady state did not converge there)")
        if self.params.get("trim", "auto").lower() == "auto":
            log.warning("jsbsim: %s; flying it anyway (another h or speed may trim, e.g. h=1000&speed=60)", msg)
            self.trim_note = msg
            return
        raise SourceError(f"jsbsim: {msg}; try another h or speed, or trim=none")

    @staticmethod
    def _script_end(path: Path) -> float:
        """The script's ``<run end=...>`` in s (60 s when it has none)."""
        try:
            run = ElementTree.parse(path).getroot().find("run")
            end = float(run.get("end", "0")) if run is not None else 0.0
        except (ElementTree.ParseError, ValueError, OSError):
            end = 0.0
        return end if end > 0 else 60.0

    # ------------------------------------------------------------ stepping
    def _read(self) -> np.ndarray:
        row = np.empty(len(_STATE_PROPS) + 9)
        row[: len(_STATE_PROPS)] = [g() for g in self._getters]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PendingDeprecationWarning)  # Tec2b is np.matrix
            row[len(_STATE_PROPS):] = np.asarray(self._tec2b()).ravel()
        return row

    @property
    def t_s(self) -> float:
        return self.k / self.fdm_rate_hz

    def step_rows(self, n: int) -> np.ndarray:
        """Step up to n times; rows of raw readings (n', 25). Fewer when the run ended."""
        nprop = len(_STATE_PROPS)
        rows = np.empty((n, nprop + 9))
        sens = np.empty((n, 6)) if self.record_sensors else None
        getters, tec2b, fdm, scen = self._getters, self._tec2b, self.fdm, self.scenario
        sg = self._sensor_getters
        rate = self.fdm_rate_hz
        done = 0
        with _quiet_stdout(), warnings.catch_warnings():
            warnings.simplefilter("ignore", PendingDeprecationWarning)  # Tec2b is np.matrix
            for i in range(n):
                if scen is not None:
                    scen.step(fdm, (self.k + i) / rate)
                alive = fdm.run()
                rows[i, :nprop] = [g() for g in getters]
                rows[i, nprop:] = np.asarray(tec2b()).ravel()
                if sens is not None:
                    sens[i] = [g() for g in sg]
                done = i + 1
                if not alive:
                    self.stop_reason = f"the JSBSim script ended at t = {(self.k + done) / rate:.3f} s"
                    break
        if sens is not None:
            self.sensors.append(sens[:done])
        return rows[:done]

    def sensor_truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """JSBSim's own CG accelerometer and gyro at the recorded states (``sensors=1``).

        Returns t_s (K,), f_ib_b (K, 3) m/s² = g0 [Nx, Ny, -Nz] (FRD; JSBSim's Nz is positive
        up), omega_ib_b (K, 3) rad/s = [pi, qi, ri], for states k = 0 .. K-1. Nx..Nz read
        after step k+1 belong to state k (FGAuxiliary runs before the forces are updated).
        """
        if not self.record_sensors:
            raise SourceError("sensor readings were not recorded (use jsbsim:...?sensors=1)")
        s = np.concatenate(self.sensors, axis=0)
        k = len(s) - 1
        f = G0_FT * FT * s[1:, 0:3] * np.array([1.0, 1.0, -1.0])
        w = s[:k, 3:6]
        return np.arange(k) / self.fdm_rate_hz, f, w

    def close(self) -> None:
        self.fdm = None
        self._cleanup()


def rows_to_knots(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Raw readings (N, 25) -> knot arrays (SI, ECEF) for ``HermitePiece``."""
    r_e = rows[:, 0:3] * FT
    uvw = rows[:, 3:6] * FT
    uvw_dot = rows[:, 6:9] * FT
    omega = rows[:, 9:12]
    alpha = rows[:, 12:15]
    C_e_b = rows[:, 16:25].reshape(-1, 3, 3)
    C_b_e = np.swapaxes(C_e_b, -1, -2)
    v_e = np.einsum("nij,nj->ni", C_b_e, uvw)
    a_e = np.einsum("nij,nj->ni", C_b_e, uvw_dot + _skew_cross(omega, uvw))
    return {"r_e": r_e, "v_e": v_e, "a_e": a_e, "C_b_e": C_b_e, "omega_eb_b": omega,
            "alpha_eb_b": alpha, "h_agl_m": rows[:, 15] * FT}


def _first_bad(rows: np.ndarray, max_g: float) -> tuple[int, str] | None:
    """Index of the first unusable reading and why: NaN/inf, the centre of gravity below the
    terrain, or an impact (earth-relative acceleration above ``max_g`` g; JSBSim's gear
    absorbs any touchdown, so an impact shows up as a huge gear force, not as a failure).
    """
    with np.errstate(invalid="ignore", over="ignore"):
        finite = np.isfinite(rows).all(axis=1)
        uvw, uvw_dot, omega = rows[:, 3:6], rows[:, 6:9], rows[:, 9:12]
        acc = np.linalg.norm(uvw_dot + _skew_cross(omega, uvw), axis=1) * FT
        below = rows[:, 15] < 0.0
        impact = acc > max_g * G0_FT * FT
    bad = ~finite | below | impact
    if not bad.any():
        return None
    i = int(np.argmax(bad))
    if not finite[i]:
        return i, "the JSBSim state became NaN/infinite"
    if below[i]:
        return i, "the aircraft crashed (centre of gravity below the terrain)"
    return i, f"the aircraft crashed (impact of {acc[i] / (G0_FT * FT):.0f} g > max_g={max_g:g})"


class JsbsimSource(TruthSource):
    """Live JSBSim truth source: one segment whose pieces are stepped chunk by chunk."""

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        super().__init__(spec, options)
        self.flight = JsbsimFlight(spec, options)
        chunk_s = float(options.get("chunk_s") or 1.0)
        if not chunk_s > 0:
            raise UsageError(f"chunk_s must be positive, got {chunk_s}")
        self.chunk_samples = max(1, int(round(chunk_s * self.flight.imu_rate_hz)))
        t0 = _num(self.flight.params, "t0", 0.0)
        self.t0_ns = int(round(float(t0) * 1e9))  # type: ignore[arg-type]
        self._started = False

    def duration_hint_s(self) -> float:
        """Seconds the flight is set to last (it may end earlier: a script's end, a crash)."""
        return float(self.flight.duration_s)

    @property
    def events(self) -> dict[str, float]:
        """Scenario instants reached so far (name -> s from the start)."""
        scen = self.flight.scenario
        return dict(scen.events) if scen is not None else {}

    def describe(self) -> dict[str, Any]:
        f = self.flight
        out: dict[str, Any] = {
            "name": self.spec, "kind": f.kind, "target": f.name,
            "fdm_rate_hz": f.fdm_rate_hz, "fdm_steps_per_imu_sample": f.ratio,
            "duration_s": f.duration_s, "events": self.events,
        }
        try:
            import jsbsim

            out["jsbsim_version"] = jsbsim.__version__
        except Exception:  # pragma: no cover - describe must not fail
            pass
        if f.stop_reason:
            out["stop_reason"] = f.stop_reason
        if f.scenario is not None:
            out["scenario"] = dict(f.scenario.p)
        if f.trim_note:
            out["trim"] = f.trim_note
        return out

    def segments(self) -> Iterator[Segment]:
        if self._started:
            raise SourceError("a live JSBSim source can only be streamed once")
        self._started = True
        label = f"jsbsim:{self.flight.name}"
        yield Segment(t0_ns=self.t0_ns, pieces=self._pieces(), label=label)

    def _pieces(self) -> Iterator[HermitePiece]:
        f = self.flight
        m = f.ratio
        prev = f._first[None, :]
        total = f.n_steps
        while f.k < total:
            n = min(self.chunk_samples * m, total - f.k)
            rows = f.step_rows(n)
            bad = _first_bad(rows, f.max_g)
            if bad is not None:
                i, why = bad
                msg = f"{why} at t = {(f.k + i + 1) / f.fdm_rate_hz:.3f} s"
                if f.strict:
                    raise SourceError(f"{msg} ({self.spec})")
                f.stop_reason = msg
                rows = rows[:i]
            # keep whole IMU intervals only
            usable = (len(rows) // m) * m
            rows = rows[:usable]
            if usable:
                k0 = f.k
                # Knots on the IMU grid: with several FDM steps per IMU interval the states in
                # between are not knots, so each IMU interval is one smooth quintic that the
                # pipeline's Gauss-Legendre nodes integrate exactly (a knot inside an interval
                # is a jerk discontinuity they would not). The interval's velocity and attitude
                # change are still exactly JSBSim's.
                knots_rows = np.concatenate([prev, rows], axis=0)[::m]
                kn = rows_to_knots(knots_rows)
                t = (k0 + m * np.arange(usable // m + 1)) / f.fdm_rate_hz
                piece = HermitePiece(t, kn["r_e"], kn["v_e"], kn["a_e"], kn["C_b_e"],
                                     kn["omega_eb_b"], kn["alpha_eb_b"])
                prev = rows[-1:]
                f.k = k0 + usable
                yield piece
            if f.stop_reason is not None:
                if bad is not None:
                    log.warning("jsbsim: stopping cleanly: %s", f.stop_reason)
                else:
                    log.info("jsbsim: %s", f.stop_reason)
                break
            if usable == 0:
                break

    def close(self) -> None:
        self.flight.close()
