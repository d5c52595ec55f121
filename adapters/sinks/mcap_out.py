"""MCAP output for ROS 2 (``ros2bag`` / ``ros2 bag play``) and Foxglove.

Target ``PATH.mcap`` with optional query parameters
(``run.mcap?profile=foxglove&fix_rate_hz=5``), which override the ``[sink_options.mcap]``
options. Options (docs/mcap.md has the topics and frames):

``profile``            ``ros2`` (default: CDR, ROS types) or ``foxglove`` (JSON, Foxglove schemas)
``foxglove_encoding``  ``json`` (default) or ``protobuf`` (foxglove profile)
``compression``        ``zstd`` (default), ``lz4`` or ``none``
``truth_rate_hz``      /imu/truth (default 50)          ``fix_rate_hz``    /platform/fix (10)
``odom_rate_hz``       /platform/odom, /imu/odom (50)   ``tf_rate_hz``     /tf (50)
``joint_state_rate_hz`` /gimbal/joint_states (50)     -- 0 disables a topic; /imu/data and
                       /imu/increments always carry every IMU sample
``chunk_bytes``        uncompressed MCAP chunk size (default 1 MiB)
``chunk_s``            longest stretch of log time in one chunk (0: bounded by size only); default
                       1 s in live runs (--realtime, --speed, a SITL bridge), else 0. A killed run
                       keeps every chunk closed before (``agisim-replay recover`` rebuilds the
                       file); live runs also fsync each chunk (a power loss keeps them too)
``overwrite``, ``quiet`` (from the command line)

Log and header times are the stream clock (``chunk.time_ns()``), never the wall clock; a
``agisim-replay`` metadata record holds the tool version, the effective config (JSON), the seed
and the source's name and SHA-256. The file is written as ``PATH.mcap.partial`` and renamed when
finished; ``close("interrupted")`` still finishes it (summary and indexes), ``close("failed")``
deletes it.
"""

from __future__ import annotations

import json
import os
from typing import Any
from urllib.parse import parse_qsl

import numpy as np

from agisim_replay.errors import SinkError, UsageError
from agisim_replay.plugins import ImuSink
from agisim_replay.records import ImuChunk, RunInfo

from .mcap_stream import RATE_DEFAULTS, PieceBuffer, ProfileOptions, TopicSet, blocks, is_live, set_blocks
from .mcap_writer import McapFileWriter, MessageBatch

COMPRESSIONS = ("zstd", "lz4", "none")


def _as_bool(key: str, value: Any) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise UsageError(f"mcap option {key}={value!r} must be true or false")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, "__dataclass_fields__"):
        return {k: getattr(obj, k) for k in obj.__dataclass_fields__}
    return str(obj)


def _finite(obj: Any) -> Any:
    """Replace non-finite floats (invalid in strict JSON) by the strings "NaN", "Infinity"."""
    if isinstance(obj, float) and not np.isfinite(obj):
        return "NaN" if obj != obj else ("Infinity" if obj > 0 else "-Infinity")
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _dumps(obj: Any) -> str:
    """Canonical strict JSON (sorted keys, no spaces, numpy converted, no NaN literals)."""
    plain = json.loads(json.dumps(obj, default=_json_default))
    return json.dumps(_finite(plain), sort_keys=True, separators=(",", ":"), allow_nan=False)


def portable_config(config: dict[str, Any] | None) -> dict[str, Any]:
    """The run configuration with every output file reduced to its file name (targets with a
    scheme, such as ``mavlink+udpout://...``, are kept): where a file was written is not part
    of what it holds, so two runs of the same input give the same bytes in any directory."""
    from agisim_replay.plugins import split_scheme

    out = dict(config or {})
    if isinstance(out.get("outputs"), list):
        out["outputs"] = [t if split_scheme(str(t)) else os.path.basename(str(t)) for t in out["outputs"]]
    return out


class McapSink(ImuSink):
    """Writes ``.mcap`` files (see the module docstring for options, topics and frames)."""

    section = "mcap"
    live = False  # a file: each piece of the stream is written after the live outputs have it
    multi_imu = True  # several IMU instances, each under /imu/<name>/

    def __init__(self, target: str, options: dict[str, Any]) -> None:
        super().__init__(target, options)
        path, _, query = target.partition("?")
        merged: dict[str, Any] = dict(options or {})
        try:
            merged.update(parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query)))
        except ValueError as err:
            raise UsageError(f"bad query string in {target!r}: {err}") from err
        known = {"profile", "foxglove_encoding", "compression", "chunk_bytes", "chunk_s", "overwrite", "quiet",
                 *RATE_DEFAULTS}
        unknown = sorted(set(merged) - known)
        if unknown:
            raise UsageError(f"unknown mcap option(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        self.path = path
        self.partial = path + ".partial"
        self.options = ProfileOptions.parse(merged, "mcap")
        self.profile, self.foxglove_encoding, self.rates = (
            self.options.profile, self.options.foxglove_encoding, self.options.rates)
        self.compression = str(merged.get("compression", "zstd")).lower()
        if self.compression not in COMPRESSIONS:
            raise UsageError(f"mcap compression {self.compression!r} is not one of {', '.join(COMPRESSIONS)}")
        try:
            self.chunk_bytes = int(merged.get("chunk_bytes", 1 << 20))
        except (TypeError, ValueError):
            raise UsageError(f"mcap option chunk_bytes={merged['chunk_bytes']!r} must be an integer") from None
        if self.chunk_bytes < 1024:
            raise UsageError("mcap option chunk_bytes must be at least 1024")
        self.chunk_s: float | None = None  # None: by the run (1 s when live, else 0), set in open()
        if "chunk_s" in merged:
            try:
                self.chunk_s = float(merged["chunk_s"])
            except (TypeError, ValueError):
                raise UsageError(f"mcap option chunk_s={merged['chunk_s']!r} must be a number of seconds") from None
            if not (np.isfinite(self.chunk_s) and self.chunk_s >= 0):
                raise UsageError("mcap option chunk_s must be a finite number of seconds >= 0 (0: no time bound)")
        self.overwrite = _as_bool("overwrite", merged.get("overwrite", False))
        self.quiet = _as_bool("quiet", merged.get("quiet", False))
        self._file: Any = None
        self._writer: McapFileWriter | None = None
        self._set: TopicSet | None = None
        self._channels: list[int] = []  # channel id of each topic of the set
        self._info: RunInfo | None = None
        self._samples = 0
        # pieces not encoded yet (see write): held until the stream enters the next chunk slot
        self._held = PieceBuffer(self._slot_ended)
        self._t_first: int | None = None
        self._t_last: int | None = None

        self._check_target()  # fail before any work is done (checked again in open)

    def _check_target(self) -> None:
        path = self.path
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise SinkError(f"cannot write {path}: directory {folder} does not exist")
        if os.path.isdir(path):
            raise SinkError(f"cannot write {path}: it is a directory")
        if os.path.lexists(path) and not self.overwrite:
            raise SinkError(f"{path} already exists (use --overwrite to replace it)")
        if not os.access(folder, os.W_OK):
            raise SinkError(f"cannot write {path}: no write permission in {folder}")

    # ------------------------------------------------------------------ open
    def open(self, info: RunInfo) -> None:
        path = self.path
        self._check_target()
        try:
            self._file = open(self.partial, "w+b")  # noqa: SIM115 - closed in close()
        except OSError as err:
            raise SinkError(f"cannot write {path}: {err.strerror or err}") from err
        try:
            self._start(info)
        except BaseException:
            self._discard()
            raise

    def _slot_ended(self, t0_ns: int, t1_ns: int) -> bool:
        ns = int(round((self.chunk_s or 0.0) * 1e9))
        return not ns or t0_ns // ns != t1_ns // ns

    def _start(self, info: RunInfo) -> None:
        self._info = info
        live = is_live(info.config)
        if self.chunk_s is None:
            self.chunk_s = 1.0 if live else 0.0
        self._set = TopicSet(info, self.options)
        w = McapFileWriter(
            self._file,
            profile="ros2" if self.profile == "ros2" else "",
            library=f"agisim-replay/{info.version}",
            compression=self.compression,
            chunk_bytes=self.chunk_bytes,
            chunk_ns=int(round(self.chunk_s * 1e9)),
            sync=live,  # a live run cannot be run again: survive a power loss, not only a kill
        )
        self._writer = w
        try:
            w.start()
            for topic, _dec in self._set.topics:
                data = topic.schema_text
                data = data.encode("utf-8") if isinstance(data, str) else data
                sid = w.add_schema(topic.schema_name, topic.schema_encoding, data)
                # the ros2 profile requires offered_qos_profiles; "[]" (no recorded offers)
                # makes `ros2 bag play` publish with its default QoS on every distro
                meta = {"offered_qos_profiles": "[]"} if self.profile == "ros2" else {}
                self._channels.append(w.add_channel(topic.topic, topic.message_encoding, sid, meta))
            source = dict(info.source or {})
            config = portable_config(info.config)
            w.add_metadata(
                "agisim-replay",
                {
                    "tool": "agisim-replay",
                    "version": str(info.version),
                    "config": _dumps(config),
                    "seed": str(info.seed),
                    "source_name": str(source.get("name", "")),
                    "source_sha256": str(source.get("sha256", "")),
                    "source": _dumps(source),
                    "t0_ns": str(int(info.t0_ns)),
                    "imu_rate_hz": repr(float(info.imu_rate_hz)),
                    "geometry": _dumps(info.geometry),
                    "noise_f_sd": _dumps(np.asarray(info.noise_f_sd, dtype=float)),
                    "noise_omega_sd": _dumps(np.asarray(info.noise_omega_sd, dtype=float)),
                    "profile": self.profile,
                    "sink_options": _dumps(
                        {"compression": self.compression, "foxglove_encoding": self.foxglove_encoding,
                         "chunk_bytes": self.chunk_bytes, "chunk_s": self.chunk_s, **self.rates}
                    ),
                    "frames": (
                        "ROS REP-103/105: imu_link FLU; map = ENU fixed at the first platform "
                        "position, odom = map; tf map->odom->base_link->gimbal_pan->gimbal_tilt->"
                        "gimbal_roll->imu_link"
                    ),
                    **self._imus_metadata(info),
                },
            )
        except OSError as err:
            raise SinkError(f"cannot write {self.path}: {err.strerror or err}") from err

    def _imus_metadata(self, info: RunInfo) -> dict[str, str]:
        """Several IMUs: each instance (name, mount, preset, seed stream, rate, noise SDs) and
        where its topics are; nothing for a file of one IMU (its record stays as it was)."""
        if len(info.imus) < 2:
            return {}
        imus = [{**inf.imu, "topics": f"/imu/{inf.imu_name}/",
                 "noise_f_sd": np.asarray(inf.noise_f_sd, dtype=float),
                 "noise_omega_sd": np.asarray(inf.noise_omega_sd, dtype=float)} for inf in info.imus]
        return {"imus": _dumps(imus)}

    # ------------------------------------------------------------------ write
    def write(self, chunk: ImuChunk) -> None:
        """Encode and write ``chunk``. Small pieces (a paced run hands over one sample at a
        time) are held until the stream enters the next ``chunk_s`` slot and then encoded as one
        block: the file gets the same chunks, at a fraction of the per-call cost."""
        if self._writer is None or self._info is None or self._set is None:
            raise SinkError("mcap sink: write() before open()")
        if self._set.infos:  # a file of several IMUs: the chunk is one of them
            self.write_set([chunk])
            return
        if len(chunk) == 0:
            return
        self._check_times([chunk])
        self._encode(self._held.add(chunk))

    def write_set(self, chunks: list[ImuChunk]) -> None:
        """Several IMU instances of one stretch of time (each chunk named by its instance),
        encoded together: one time order for every topic of the file."""
        if self._writer is None or self._info is None or self._set is None:
            raise SinkError("mcap sink: write() before open()")
        if not self._set.infos:  # a file of one IMU
            for c in chunks:
                self.write(c)
            return
        chunks = [c for c in chunks if len(c)]
        if not chunks:
            return
        self._check_times(chunks)
        try:
            for part in set_blocks(chunks):
                self._write_block(part)
        except OSError as err:
            raise SinkError(f"cannot write {self.path}: {err.strerror or err}") from err
        except ValueError as err:  # an instance the file was not opened with
            raise SinkError(f"mcap sink: {err}") from err

    def _check_times(self, chunks: list[ImuChunk]) -> None:
        t_min = min(int(c.t0_ns) + int(round(float(np.min(c.t_s)) * 1e9)) for c in chunks)
        if t_min < 0:
            raise SinkError(f"cannot write {self.path}: MCAP log times must be >= 0 ns, got {t_min}")

    def _encode(self, chunks: list[ImuChunk]) -> None:
        try:
            for chunk in chunks:
                for block in blocks(chunk):
                    self._write_block([block])
        except OSError as err:
            raise SinkError(f"cannot write {self.path}: {err.strerror or err}") from err

    def _write_block(self, block: list[ImuChunk]) -> None:
        assert self._writer is not None and self._set is not None
        enc = self._set.encode_set(block)
        cid = self._channels
        # one stretch of time in two adds: close chunks only once both are in (time order)
        self._writer.add_sampled(enc.t_ns, [(cid[i], rows, rec) for i, rows, rec in enc.fixed], defer=True)
        self._writer.add_batches([MessageBatch(cid[i], t, p) for i, t, p in enc.other], defer=True)
        self._writer.maybe_flush()
        counted = self._set.samples_of(block)
        if counted is not None and len(counted):
            t_ns = counted.time_ns()
            self._samples += len(counted)
            self._t_first = int(t_ns[0]) if self._t_first is None else self._t_first
            self._t_last = int(t_ns[-1])

    # ------------------------------------------------------------------ close
    def _discard(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass
            self._file = None
        try:
            os.unlink(self.partial)
        except FileNotFoundError:
            pass
        self._writer = None

    def close(self, status: str) -> str | None:
        if status not in ("ok", "interrupted", "failed"):
            raise ValueError(f"unknown close status {status!r}")
        if self._file is None:
            return None
        if status == "failed" or self._writer is None:
            self._discard()
            return None
        try:
            held = self._held.drain()  # the held pieces (cannot write them: a SinkError, nothing kept)
            self._encode([held] if held is not None else [])
        except SinkError:
            self._discard()
            raise
        try:
            self._writer.recover()
            span = 0.0 if self._t_first is None else (self._t_last - self._t_first) * 1e-9  # type: ignore[operator]
            self._writer.add_metadata(
                "agisim-replay.run",
                {
                    "status": status,
                    "imu_samples": str(self._samples),
                    "first_time_ns": str(self._t_first if self._t_first is not None else ""),
                    "last_time_ns": str(self._t_last if self._t_last is not None else ""),
                    # what the run learnt as it went (the stabilise loop's limit counts)
                    **({"report": _dumps(self._info.report)} if self._info is not None and self._info.report else {}),
                },
            )
            self._writer.finish()
            self._file.close()
            self._file = None
            if os.path.lexists(self.path) and not self.overwrite:
                raise SinkError(f"{self.path} appeared while writing; finished file left at {self.partial}")
            os.replace(self.partial, self.path)
        except OSError as err:
            self._discard()
            raise SinkError(f"cannot finish {self.path}: {err.strerror or err}") from err
        what = f"{self._samples} IMU samples, {span:.1f} s, {len(self._channels)} topics"
        if status == "interrupted":
            return f"interrupted: {self.path} is a finished MCAP file of what was written ({what})"
        return f"wrote {self.path} ({what})"
