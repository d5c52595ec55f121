"""ArduPilot DataFlash ``.bin`` logs as a platform truth source (pymavlink ``DFReader``).

What is taken from where (``truth="nav"``, the default):

* attitude: ``ATT`` Roll/Pitch/Yaw (deg; the attitude the AHRS flew with), rotated from the
  vehicle frame to the IMU board by the ``AHRS_TRIM_X/Y`` parameters:
  ``C_bc_n = C_att @ M(trim_x, trim_y, 0)`` (DESIGN §4). Option ``attitude="ekf"`` takes the
  EKF quaternion (``XKQ``/``NKQ``/``NKQ1``, already in IMU axes, no trim) instead, and
  ``attitude="ahr2"`` the secondary AHRS (``AHR2``, trim applied).
* velocity: ``XKF1`` (EKF3) or ``NKF1`` (EKF2) VN/VE/VD (m/s). The EKF type is the one
  ``AHRS_EKF_TYPE`` selects when it is logged, else EKF3 when present, else EKF2. With
  several cores (column ``C``) the first core logged (normally core 0, the primary at start-up)
  is used unless option ``ekf_core`` names another. In SITL logs with ``AHRS_EKF_TYPE=10``
  the AHRS flies on the simulator state, so the velocity is ``SIM2``'s (unless ``ekf_core``
  asks for an EKF).
* position: ``POS`` Lat/Lng/Alt; without ``POS``, the EKF's PN/PE/PD from its origin
  (``ORGN`` type 0); without either, ``AHR2`` Lat/Lng/Alt; without any global position, the
  EKF's PN/PE/PD from option ``origin`` (else 0°N 0°E 0 m, with a warning). It need not agree with the
  velocity (``POS`` may come from another estimator; on one shared log it is 60 m off the
  EKF velocity's integral): :func:`_logcommon.consistent_position` makes the position the
  velocity's integral, pulled onto the logged track only below 0.005 Hz. The altitudes are AMSL and
  DataFlash carries no geoid separation, so AMSL is used as ellipsoidal height (documented;
  the geoid undulation, at most ~100 m, changes gravity by < 3e-4 m/s²).
* gimbal (``--gimbal source``): ``MNT`` Roll and Pitch (horizon-relative) and yaw (``YawE``
  earth-frame where logged, else ``YawB``/``Yaw`` relative to the nose), degrees, converted to
  joint angles (pan, tilt, roll) with the vehicle attitude (:func:`_logcommon.mount_to_joint`).

Resets: DataFlash carries no reset records; :func:`._logcommon.repair` detects heading jumps
with the ``IMU`` gyro (ArduPilot's in-flight yaw alignment) and position steps with the
velocity. ``XKF4``/``NKF4`` ``SS``/``FS`` of the replayed EKF feed the plausibility gate.

``truth="sim"`` (SITL logs): attitude from ``SIM`` (Q1..Q4 where logged, else Euler), position
``SIM`` Lat/Lng/Alt, velocity ``SIM2`` VN/VE/VD; no trim.

Time: ``TimeUS`` (µs since boot) for every message, ``t_s = TimeUS / 1e6``. ``t0_ns`` is the
UTC time of boot from ``GPS`` GWk/GMS (status >= 3D fix), or 0 without a fix.

Fields are read in bulk from the offsets ``DFReader`` indexes, with the format multipliers
``DFReader`` derives from each FMT (e.g. ``c`` x0.01, ``L`` x1e-7), so values equal
``DFReader``'s message attributes.
"""

from __future__ import annotations

import contextlib
import io
import re
from collections.abc import Iterator
from typing import Any

import numpy as np

from agisim_replay.errors import SourceError, UsageError

from . import _logcommon as lc
from . import sniff
from ._columns import Columns

_STRUCT_TO_NP = {
    "Q": "<u8", "q": "<i8", "i": "<i4", "I": "<u4", "h": "<i2", "H": "<u2", "b": "i1",
    "B": "u1", "f": "<f4", "d": "<f8", "e": "<f2",
}


@contextlib.contextmanager
def quiet_fds() -> Iterator[None]:
    """Silence fds 1 and 2 (DFReader's C indexer prints a line per bad byte) and sys.stdout/err."""
    import os
    import sys

    noise = io.StringIO()
    saved = []
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        devnull = os.open(os.devnull, os.O_WRONLY)
        for fd in (1, 2):
            saved.append((fd, os.dup(fd)))
            os.dup2(devnull, fd)
        os.close(devnull)
    except OSError:  # no real fds (embedded interpreters): Python-level redirection only
        pass
    try:
        with contextlib.redirect_stderr(noise), contextlib.redirect_stdout(noise):
            yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


_UNNAMED = "\0field"  #: dtype name of a field that its (damaged) FMT record does not name


def _field_names(columns: list[str], n_fields: int) -> list[str]:
    """Names of a message's ``n_fields`` fields from its FMT columns, as ``DFReader`` maps them:
    column i names field i; a FMT damaged into more columns than fields has the extra ones
    ignored, into fewer leaves fields unnamed; of a repeated name the last field wins."""
    last = {c: i for i, c in enumerate(columns[:n_fields]) if c}
    return [columns[i] if i < len(columns) and last.get(columns[i]) == i else f"{_UNNAMED}{i}"
            for i in range(n_fields)]


class DataflashFile:
    """Bulk column access to a DataFlash log through ``DFReader``'s index."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.size = lc.check_file(path, "DataFlash log")
        try:
            from pymavlink import DFReader
        except ImportError as err:  # pragma: no cover - dependency of the package
            raise SourceError("reading .bin logs needs pymavlink (pip install pymavlink)") from err
        sniff.expect(path, "dataflash")  # every DataFlash log starts with the FMT of FMT
        try:
            with quiet_fds():
                reader = DFReader.DFReader_binary(path, zero_time_base=False)
        except Exception as err:  # DFReader raises anything on garbage
            raise SourceError(f"{path}: not a readable ArduPilot DataFlash log ({lc.one_line(err)})") from err
        self.reader = reader
        names = [n for n in reader.name_to_id if n != "FMT"]
        counts = {n: self.count(n) for n in names}
        if not any(counts.values()):
            self.close()
            raise SourceError(f"{path}: not an ArduPilot DataFlash log (no FMT-described messages)")
        self.counts = counts
        self._raw = np.frombuffer(reader.data_map, dtype=np.uint8)
        self.truncated_at = self._find_truncation()
        self.params = self._params()

    def close(self) -> None:
        self._raw = None  # type: ignore[assignment]
        reader = getattr(self, "reader", None)
        if reader is not None:
            with contextlib.suppress(Exception):
                reader.data_map.close()
            with contextlib.suppress(Exception):
                reader.filehandle.close()
            self.reader = None

    # -- index
    def has(self, name: str) -> bool:
        return self.count(name) > 0

    def count(self, name: str) -> int:
        r = self.reader
        if name not in r.name_to_id:
            return 0
        return len(r.offsets[r.name_to_id[name]])

    def columns_of(self, name: str) -> list[str]:
        r = self.reader
        if name not in r.name_to_id:
            return []
        fmt = r.formats[r.name_to_id[name]]
        n_fields = len(re.findall(r"[a-zA-Z]", fmt.msg_struct.lstrip("<>=")))
        return [c for c in _field_names(list(fmt.columns), n_fields) if not c.startswith(_UNNAMED)]

    def _find_truncation(self) -> int | None:
        """Byte offset where a message is cut by the end of the file, or None."""
        r = self.reader
        end = 0
        for name, n in self.counts.items():
            if n:
                fmt = r.formats[r.name_to_id[name]]
                last = int(r.offsets[r.name_to_id[name]][-1])
                end = max(end, last + fmt.len)
        if end > self.size:  # the last indexed message runs past the end of the file
            return max(int(r.offsets[r.name_to_id[n]][-1]) for n, c in self.counts.items() if c)
        tail = bytes(self._raw[end:])
        k = tail.find(b"\xa3\x95")
        return end + k if k >= 0 else None

    def table(self, name: str, cols: list[str] | None = None) -> Columns:
        """Columns of every complete message ``name`` as arrays, DFReader multipliers applied."""
        r = self.reader
        if name not in r.name_to_id:
            return Columns(self.path, name, defined_by="FMT record")
        mtype = r.name_to_id[name]
        fmt = r.formats[mtype]
        offs = np.asarray(r.offsets[mtype], dtype=np.int64)
        offs = offs[offs + fmt.len <= self.size]
        parts = re.findall(r"(\d*)([a-zA-Z])", fmt.msg_struct.lstrip("<>="))
        names = _field_names(fmt.columns, len(parts))
        dt_fields = []
        for col, (num, ch) in zip(names, parts, strict=True):
            if ch == "s":
                dt_fields.append((col, f"S{int(num or 1)}"))
            else:
                dt_fields.append((col, _STRUCT_TO_NP[ch]))
        dtype = np.dtype(dt_fields)
        body = fmt.len - 3
        if dtype.itemsize != body:
            raise SourceError(f"{self.path}: format of {name} does not match its length")
        rec = np.empty(len(offs), dtype=dtype)
        cols_idx = 3 + np.arange(body, dtype=np.int64)
        for a in range(0, len(offs), 1 << 16):  # gather in blocks: bounded index memory
            blk = offs[a:a + (1 << 16)]
            rec[a:a + len(blk)] = np.ascontiguousarray(self._raw[blk[:, None] + cols_idx]).view(dtype).reshape(len(blk))
        out = Columns(self.path, name, defined_by="FMT record")
        for i, col in enumerate(names):
            if col.startswith(_UNNAMED) or (cols is not None and col not in cols):
                continue
            v = rec[col]
            if v.dtype.kind == "S":
                out[col] = v
                continue
            mult = fmt.msg_mults[i] if i < len(fmt.msg_mults) else None
            if mult is not None:
                v = v.astype(float)
                v = v / (1.0 / mult) if 0.0 < mult < 1.0 else v * mult
            out[col] = v
        if "TimeUS" not in out and "TimeMS" in names:  # pre-2015 logs: ms since boot
            out["TimeUS"] = rec["TimeMS"].astype(np.uint64) * np.uint64(1000)
        return out

    def _params(self) -> dict[str, float]:
        t = self.table("PARM", ["Name", "Value"])
        out: dict[str, float] = {}
        if not t:
            return out
        if not {"Name", "Value"} <= set(t) or t["Name"].dtype.kind != "S":
            lc.log.warning("%s: PARM messages unreadable (is their FMT record damaged?): replaying without "
                           "the log's parameters", self.path)
            return out
        for name, val in zip(t["Name"], t["Value"], strict=True):
            key = name.split(b"\0", 1)[0].decode("ascii", "replace")
            out.setdefault(key, float(val))  # the first value logged (the flight's set-up)
        return out


def _t(tab: dict[str, np.ndarray]) -> np.ndarray:
    return np.asarray(tab["TimeUS"], dtype=float) / 1e6


def _trim_matrix(trim_x: float, trim_y: float) -> np.ndarray:
    """M(trim_x, trim_y, 0): Groves Euler DCM of the AHRS trim (vehicle -> IMU board)."""
    return lc.euler_deg_to_dcm(np.degrees([trim_x]), np.degrees([trim_y]), [0.0])[0]


class DataflashSource(lc.LogSource):
    """ArduPilot DataFlash log replay (see the module docstring for what comes from where).

    Own options: ``ekf_core`` (int or None), ``attitude`` ("att", "ekf", "ahr2").
    """

    FORMAT = "dataflash"
    OWN = {"ekf_core": None, "attitude": "att"}

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        super().__init__(spec, options)
        self.path = spec.split("?", 1)[0]
        self.opts = lc.parse_options(options, self.OWN)
        core = self.opts.extra["ekf_core"]
        if core is not None:
            try:
                core = int(core)
            except (TypeError, ValueError) as err:
                raise UsageError(f"source option ekf_core must be an integer, got {core!r}") from err
            if core < 0:
                raise UsageError(f"source option ekf_core must be >= 0, got {core}")
        self.ekf_core: int | None = core
        self.attitude = str(self.opts.extra["attitude"]).lower()
        if self.attitude not in ("att", "ekf", "ahr2"):
            raise UsageError(f"source option attitude must be att, ekf or ahr2, got {self.attitude!r}")
        self.df = DataflashFile(self.path)
        self.name = self.path
        self.ekf_status = ""  #: XKF4/NKF4 of the EKF whose velocity is replayed ("" = none)
        self.params = self.df.params
        self.t0_ns = self._epoch()
        try:
            self.nav = self._nav()
            self.nav.airframe, self.nav.airframe_how = lc.ardupilot_airframe(self._messages(), self.params)
            self.repair_nav()
        except Exception:
            self.df.close()
            raise
        if self.df.truncated_at is not None:
            lc.log.warning(
                "%s: the log is cut (a message at byte %d of %d is incomplete); replaying up to t=%.3f s",
                self.name, self.df.truncated_at, self.df.size, float(self.nav.att.t_s[-1]),
            )

    # -- TruthSource
    def close(self) -> None:
        self.df.close()

    # -- parsing
    def _epoch(self) -> int:
        for name in ("GPS", "GPS[0]"):
            tab = self.df.table(name, ["TimeUS", "Status", "GMS", "GWk"])
            if tab:
                break
        if not tab or not {"TimeUS", "Status", "GMS", "GWk"} <= set(tab):
            return 0
        if "I" in self.df.columns_of("GPS"):
            tab = tab.where(self.df.table("GPS", ["I"])["I"] == 0)
        ok = (tab["Status"] >= 3) & (tab["GWk"] > 0)
        if not np.any(ok):
            return 0
        unix = lc.gps_to_unix_s(tab["GWk"][ok], tab["GMS"][ok])
        boot = float(np.median(unix - _t(tab)[ok]))
        return int(round(boot * 1e6)) * 1000

    def _instance(self, name: str, col: str, want: int | None) -> Columns:
        tab = self.df.table(name)
        if not tab or col not in tab:
            return tab
        vals = np.unique(tab[col])
        pick = int(vals.min()) if want is None else want
        if pick not in vals:
            raise UsageError(f"{self.name}: {name} has no {col}={pick} (logged: {list(map(int, vals))})")
        return tab.where(tab[col] == pick)

    def _ekf_name(self) -> str:
        typ = self.params.get("AHRS_EKF_TYPE")
        have3, have2 = self.df.has("XKF1"), self.df.has("NKF1")
        if typ == 3 and have3:
            return "XKF1"
        if typ == 2 and have2:
            return "NKF1"
        if have3:
            return "XKF1"
        if have2:
            return "NKF1"
        raise SourceError(f"{self.name}: no EKF velocity (XKF1/NKF1 messages) in the log")

    def _ekf_table(self) -> tuple[str, dict[str, np.ndarray]]:
        name = self._ekf_name()
        if "C" in self.df.columns_of(name):
            return name, self._instance(name, "C", self.ekf_core)
        if self.ekf_core not in (None, 0):
            second = {"NKF1": "NKF6", "XKF1": "XKF6"}[name]
            if self.ekf_core == 1 and "VN" in self.df.columns_of(second) and self.df.has(second):
                return second, self.df.table(second)
            raise UsageError(f"{self.name}: EKF core {self.ekf_core} is not logged")
        return name, self.df.table(name)

    def _trim(self) -> np.ndarray:
        tx = float(self.params.get("AHRS_TRIM_X", 0.0) or 0.0)
        ty = float(self.params.get("AHRS_TRIM_Y", 0.0) or 0.0)
        return _trim_matrix(tx, ty)

    def _nav(self) -> lc.NavLog:
        df, notes = self.df, []
        if self.opts.truth == "sim":
            sim = df.table("SIM")
            lc.require(bool(sim) and len(sim["TimeUS"]) > 1,
                       f"{self.name}: truth=sim needs SIM messages (a SITL log); none found")
            sim2 = df.table("SIM2")
            lc.require(bool(sim2) and "VN" in sim2 and len(sim2["TimeUS"]) > 1,
                       f"{self.name}: truth=sim needs SIM2 velocity (VN/VE/VD); none found")
            ts = _t(sim)
            if "Q1" in sim:
                from agisim_replay.core.rotation import quat_to_dcm

                q = np.column_stack([sim["Q1"], sim["Q2"], sim["Q3"], sim["Q4"]])
                C = np.asarray(quat_to_dcm(q))
                notes.append("attitude: SIM Q1..Q4")
            else:
                C = lc.euler_deg_to_dcm(sim["Roll"], sim["Pitch"], sim["Yaw"])
                notes.append("attitude: SIM Roll/Pitch/Yaw")
            att = lc.Stream("SIM", ts, C)
            pos = lc.Stream("SIM", ts, np.column_stack(
                [np.radians(sim["Lat"]), np.radians(sim["Lng"]), sim["Alt"]]))
            vel = lc.Stream("SIM2", _t(sim2), np.column_stack([sim2["VN"], sim2["VE"], sim2["VD"]]))
            notes += ["position: SIM Lat/Lng/Alt (AMSL used as ellipsoidal)", "velocity: SIM2"]
        elif self.params.get("AHRS_EKF_TYPE") == 10 and df.has("SIM2") and self.ekf_core is None:
            # SITL with AHRS_EKF_TYPE=10: the AHRS (ATT, POS) flew on the simulator state, so
            # the navigation velocity is the simulator's (an EKF running beside it may not be)
            sim2 = df.table("SIM2")
            vel = lc.Stream("SIM2", _t(sim2), np.column_stack([sim2["VN"], sim2["VE"], sim2["VD"]]))
            notes.append("velocity: SIM2 VN/VE/VD (AHRS_EKF_TYPE=10: the AHRS used the simulator state)")
            att = self._attitude(notes)
            pos = self._position("SIM2", {}, notes)
        else:
            ekf_name, ekf = self._ekf_table()
            lc.require(len(ekf.get("TimeUS", [])) > 1, f"{self.name}: too few {ekf_name} messages")
            status = {"XKF1": "XKF4", "NKF1": "NKF4"}.get(ekf_name, "")
            self.ekf_status = status if df.has(status) else ""
            vel = lc.Stream(ekf_name, _t(ekf), np.column_stack([ekf["VN"], ekf["VE"], ekf["VD"]]))
            notes.append(f"velocity: {ekf_name} VN/VE/VD")
            att = self._attitude(notes)
            pos = self._position(ekf_name, ekf, notes)
        gim = self._gimbal(att)
        return lc.NavLog(self.name, self.t0_ns, pos, vel, att, gim, notes)

    def _messages(self) -> list[str]:
        """The log's text messages (MSG), in order (read once)."""
        if not hasattr(self, "_msgs"):
            msg = self.df.table("MSG", ["Message"]) if self.df.has("MSG") else {}
            self._msgs = [m.split(b"\0", 1)[0].decode("ascii", "replace") for m in msg.get("Message", [])]
        return self._msgs

    def status_stretches(self) -> list[lc.Implausible]:
        """``XKF4``/``NKF4`` solution status ``SS`` and fault status ``FS`` of the EKF that gives
        the velocity (its core); nothing where the simulator state is the truth."""
        if self.opts.truth == "sim" or not self.ekf_status:
            return []
        name = self.ekf_status
        tab = self._instance(name, "C", self.ekf_core) if "C" in self.df.columns_of(name) else self.df.table(name)
        if not tab or "SS" not in tab:
            return []
        return lc.status_from_flags(_t(tab), tab["SS"], tab.get("FS"), f"{name}.SS/FS")

    def _attitude(self, notes: list[str]) -> lc.Stream:
        df = self.df
        if self.attitude == "ekf":
            from agisim_replay.core.rotation import quat_to_dcm

            for qn in ("XKQ", "XKQ1", "NKQ", "NKQ1"):
                if df.has(qn):
                    tab = self._instance(qn, "C", self.ekf_core) if "C" in df.columns_of(qn) else df.table(qn)
                    q = np.column_stack([tab["Q1"], tab["Q2"], tab["Q3"], tab["Q4"]])
                    notes.append(f"attitude: {qn} quaternion (IMU axes, no trim)")
                    return lc.Stream(qn, _t(tab), np.asarray(quat_to_dcm(q)))
            raise SourceError(f"{self.name}: attitude=ekf needs XKQ/NKQ quaternion messages; none found")
        name = "ATT" if self.attitude == "att" else "AHR2"
        tab = df.table(name, ["TimeUS", "Roll", "Pitch", "Yaw"])
        lc.require(bool(tab) and len(tab["TimeUS"]) > 1,
                   f"{self.name}: no attitude ({name} messages) in the log")
        C = lc.euler_deg_to_dcm(tab["Roll"], tab["Pitch"], tab["Yaw"]) @ self._trim()
        notes.append(f"attitude: {name} Euler with AHRS_TRIM "
                     f"({self.params.get('AHRS_TRIM_X', 0.0)}, {self.params.get('AHRS_TRIM_Y', 0.0)}) rad")
        return lc.Stream(name, _t(tab), C)

    def _position(self, ekf_name: str, ekf: dict[str, np.ndarray], notes: list[str]) -> lc.Stream:
        """``POS``; else the EKF's PN/PE/PD from ``ORGN``; else ``AHR2`` (module docstring)."""
        df = self.df
        pos = df.table("POS", ["TimeUS", "Lat", "Lng", "Alt"])
        if pos and len(pos["TimeUS"]) > 1:
            ok = (pos["Lat"] != 0) | (pos["Lng"] != 0)
            if np.sum(ok) > 1:
                if self.opts.origin is not None:
                    lc.log.warning("%s: POS is global; --origin is not used", self.name)
                notes.append("position: POS Lat/Lng/Alt (AMSL used as ellipsoidal)")
                return lc.Stream("POS", _t(pos)[ok], np.column_stack(
                    [np.radians(pos["Lat"][ok]), np.radians(pos["Lng"][ok]), pos["Alt"][ok]]))
        org = df.table("ORGN")
        if org and "PN" in ekf and "Type" in org and np.any(org["Type"] == 0):
            from agisim_replay.core import earth

            sel = org["Type"] == 0
            lat0, lon0 = np.radians(org["Lat"][sel][0]), np.radians(org["Lng"][sel][0])
            r0 = earth.geodetic_to_ecef(np.array([lat0]), np.array([lon0]),
                                        np.array([float(org["Alt"][sel][0])]))[0]
            Cne = earth.C_n_e(np.array([lat0]), np.array([lon0]))[0]
            ned = np.column_stack([ekf["PN"], ekf["PE"], ekf["PD"]])
            lat, lon, h = earth.ecef_to_geodetic(r0 + ned @ Cne.T)
            notes.append(f"position: {ekf_name} PN/PE/PD from ORGN (AMSL used as ellipsoidal)")
            return lc.Stream(ekf_name, _t(ekf), np.column_stack([lat, lon, h]))
        a2 = df.table("AHR2", ["TimeUS", "Lat", "Lng", "Alt"])
        if a2 and len(a2["TimeUS"]) > 1:
            ok = (a2["Lat"] != 0) | (a2["Lng"] != 0)
            if np.sum(ok) > 1:
                notes.append("position: AHR2 Lat/Lng/Alt (AMSL used as ellipsoidal)")
                return lc.Stream("AHR2", _t(a2)[ok], np.column_stack(
                    [np.radians(a2["Lat"][ok]), np.radians(a2["Lng"][ok]), a2["Alt"][ok]]))
        if "PN" in ekf and len(ekf["PN"]) > 1:
            # no global position at all: the EKF's local position from the user's origin
            origin = lc.local_origin(self.name, f"{ekf_name} PN/PE/PD", self.opts, notes)
            notes.append(f"position: {ekf_name} PN/PE/PD from the origin (no global position in the log)")
            return lc.Stream(ekf_name, _t(ekf), lc.local_to_geodetic(
                origin, np.column_stack([ekf["PN"], ekf["PE"], ekf["PD"]])))
        raise SourceError(f"{self.name}: no position (POS, EKF+ORGN or AHR2 messages) in the log")

    def _gimbal(self, att: lc.Stream) -> lc.Stream | None:
        if not self.df.has("MNT"):
            return None
        tab = self._instance("MNT", "I", None) if "I" in self.df.columns_of("MNT") else self.df.table("MNT")
        if "Roll" not in tab or "Pitch" not in tab:
            return None
        t = _t(tab)
        if "YawE" in tab:  # AP 4.3+: earth-frame roll/pitch/yaw of the mount
            C_m = lc.euler_deg_to_dcm(tab["Roll"], tab["Pitch"], tab["YawE"])
            return lc.mount_to_joint("MNT", t, C_m, False, att)
        yaw = tab.get("YawB", tab.get("Yaw"))
        if yaw is None:
            return None
        # roll/pitch horizon-relative, yaw relative to the nose (ArduPilot's mount reports)
        C_m = lc.euler_deg_to_dcm(tab["Roll"], tab["Pitch"], yaw)
        return lc.mount_to_joint("MNT", t, C_m, True, att)

    # -- for compare
    def recorded_imus(self) -> list[lc.RecordedImu]:
        """IMUs the vehicle logged (IMU instances, IMU2, IMU3), after INS_*_FILTER low-pass."""
        df, out = self.df, []
        lg = self.params.get("INS_GYRO_FILTER")
        la = self.params.get("INS_ACCEL_FILTER")
        cols = ["TimeUS", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"]

        def add(label: str, tab: dict[str, np.ndarray], k: int) -> None:
            if not tab or len(tab["TimeUS"]) < 2:
                return
            sfx = "" if k == 0 else str(k + 1)
            off = np.array([float(self.params.get(f"INS_POS{sfx or 1}_{a}", 0.0) or 0.0) for a in "XYZ"])
            out.append(lc.RecordedImu(
                label, _t(tab), np.column_stack([tab["GyrX"], tab["GyrY"], tab["GyrZ"]]),
                np.column_stack([tab["AccX"], tab["AccY"], tab["AccZ"]]),
                float(lg) if lg else None, float(la) if la else None, off))

        if "I" in df.columns_of("IMU"):
            tab = df.table("IMU", cols + ["I"])
            for k in np.unique(tab["I"]):
                sel = tab["I"] == k
                add(f"IMU[{int(k)}]", {c: tab[c][sel] for c in cols}, int(k))
        else:
            add("IMU", df.table("IMU", cols), 0)
            for k, name in ((1, "IMU2"), (2, "IMU3")):
                add(name, df.table(name, cols), k)
        return out

    def motor_signal(self) -> Any:
        """Motor outputs for the vibration model: ``ESC`` telemetry RPM (rev/s) where logged, else
        the motor channels of ``RCOU`` (PWM normalised to 0..1, :func:`_logcommon.ardupilot_motor_pwm`);
        None without either. Read once (the log stays open until the source closes)."""
        if hasattr(self, "_motor"):
            return self._motor
        self._motor: Any = None
        esc = self.df.table("ESC") if self.df.has("ESC") else {}
        if esc and "RPM" in esc and "Instance" in esc and np.any(esc["RPM"] > 0):
            t, inst = _t(esc), esc["Instance"].astype(int)
            ids = np.unique(inst)
            base = t[inst == ids[0]]
            cols = [np.interp(base, t[inst == i], esc["RPM"][inst == i] / 60.0) for i in ids]
            self._motor = lc.motor_signal_from(base, np.column_stack(cols), None, "rev_s", "ESC RPM",
                                               [f"ESC[{int(i)}]" for i in ids])
            return self._motor
        rc = self.df.table("RCOU") if self.df.has("RCOU") else {}
        if not rc:
            return None
        frame = next((m[7:] for m in self._messages() if m.startswith("Frame: ")), None)
        found = lc.ardupilot_motor_pwm(self.params, frame)
        if found is None:
            return None
        chans, ranges = found
        cols = [f"C{c}" for c in chans]
        if not all(c in rc for c in cols):
            return None
        self._motor = lc.motor_signal_from(_t(rc), np.column_stack([rc[c] for c in cols]), ranges, "throttle",
                                           "RCOU", cols)
        return self._motor

    def parameters(self) -> dict[str, float]:
        return dict(self.params)

