"""What the MCAP file sink and the Foxglove live view share: the profile options, the set of
topics with their decimation, and a holder that gathers small pieces of a paced stream.

``TopicSet.encode(block)`` turns one block of samples into the messages of every topic: fixed-
layout records (``(n, MESSAGE_HEADER_SIZE + size)`` rows for ``McapFileWriter.add_sampled``) and
variable ones (payload lists), each with the rows (sample indices) it is stamped at. Lower-rate
topics carry the first sample of every ``1/rate`` slot of the stream clock, so the choice does
not depend on how the stream is cut into blocks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from agisim_replay.errors import UsageError
from agisim_replay.records import ImuChunk, concat_chunks

from .mcap_topics import (
    IMU_FRAME,
    Derived,
    StreamState,
    Topic,
    foxglove_proto_topics,
    foxglove_topics,
    ros2_topics,
)
from .mcap_writer import MESSAGE_HEADER_SIZE

PROFILES = ("ros2", "foxglove")
ENCODINGS = ("json", "protobuf")
RATE_DEFAULTS = {
    "truth_rate_hz": 50.0,
    "odom_rate_hz": 50.0,
    "tf_rate_hz": 50.0,
    "fix_rate_hz": 10.0,
    "joint_state_rate_hz": 50.0,
}
#: Samples encoded per block (bounds memory for arbitrarily large chunks).
BLOCK_SAMPLES = 8192
Array = np.ndarray


def is_live(config: dict[str, Any] | None) -> bool:
    """Whether a run goes at the pace of the world: ``--realtime``/``--speed``, or a SITL bridge
    whose autopilot sets the pace (lockstep). Its outputs are watched, and cannot be rerun."""
    cfg = config or {}
    return bool(cfg.get("realtime") or cfg.get("speed")
                or any(str(t).startswith("sitl+") for t in cfg.get("outputs") or []))


@dataclass(frozen=True)
class ProfileOptions:
    """Message profile (``ros2``/``foxglove``), Foxglove encoding and the topic rates (Hz)."""

    profile: str
    foxglove_encoding: str
    rates: dict[str, float]

    @staticmethod
    def parse(merged: dict[str, Any], section: str) -> ProfileOptions:
        """From a sink's merged options; a bad value is a UsageError naming ``section``."""
        profile = str(merged.get("profile", "ros2")).lower()
        if profile not in PROFILES:
            raise UsageError(f"{section} profile {profile!r} is not one of {', '.join(PROFILES)}")
        encoding = str(merged.get("foxglove_encoding", "json")).lower()
        if encoding not in ENCODINGS:
            raise UsageError(f"{section} foxglove_encoding {encoding!r} is not json or protobuf")
        if "foxglove_encoding" in merged and profile != "foxglove":
            raise UsageError(f"{section} option foxglove_encoding applies to profile=foxglove only")
        return ProfileOptions(profile, encoding, {k: _as_rate(section, k, merged.get(k, v))
                                                  for k, v in RATE_DEFAULTS.items()})

    def topics(self, info: Any, imu_frame: str = IMU_FRAME) -> list[Topic]:
        """The profile's topics for ``info``; ``imu_frame``: frame id of the ``/imu/*`` messages."""
        if self.profile == "ros2":
            return ros2_topics(info, imu_frame)
        if self.foxglove_encoding == "protobuf":
            return foxglove_proto_topics(info, imu_frame)
        return foxglove_topics(info, imu_frame)


def _as_rate(section: str, key: str, value: Any) -> float:
    try:
        rate = float(value)
    except (TypeError, ValueError):
        raise UsageError(f"{section} option {key}={value!r} must be a rate in Hz (0 disables)") from None
    if not np.isfinite(rate) or rate < 0:
        raise UsageError(f"{section} option {key}={value!r} must be a finite rate >= 0 Hz")
    return rate


class _Decimator:
    """Selects samples for a topic published at ``rate_hz``: the first sample in each
    ``1/rate`` slot of the absolute stream clock (so chunking does not change the choice)."""

    def __init__(self, rate_hz: float | None, imu_rate_hz: float) -> None:
        self.all = rate_hz is None or rate_hz >= imu_rate_hz * (1.0 - 1e-9)
        self.off = rate_hz == 0
        self.period_ns = 0 if self.all or self.off else int(round(1e9 / float(rate_hz)))  # type: ignore[arg-type]
        self.last_slot: int | None = None

    def select(self, t_ns: Array) -> Array:
        n = t_ns.shape[0]
        if self.off or n == 0:
            return np.zeros(0, dtype=np.int64)
        if self.all:
            return np.arange(n)
        slot = np.floor_divide(t_ns, self.period_ns)
        prev = np.empty_like(slot)
        prev[1:] = slot[:-1]
        prev[0] = slot[0] - 1 if self.last_slot is None else self.last_slot
        self.last_slot = int(slot[-1])
        return np.nonzero(slot != prev)[0]


@dataclass
class Encoded:
    """Messages of one block: ``t_ns`` (n,) sample times; ``fixed``: (topic index, rows, records
    with a MESSAGE_HEADER_SIZE prefix); ``other``: (topic index, log times, payload) where the
    payload is a list of bytes or ``(flat uint8, lengths)``."""

    t_ns: Array
    fixed: list[tuple[int, Array, Array]]
    other: list[tuple[int, Array, Any]]

    def messages(self) -> list[tuple[int, int, bytes]]:
        """Every message as ``(log time ns, topic index, payload bytes)`` in the file's order:
        by log time, then fixed-layout topics before the others, then by topic."""
        out: list[tuple[int, int, int, bytes]] = []
        for i, rows, rec in self.fixed:
            body = rec[:, MESSAGE_HEADER_SIZE:]
            out += [(t, 0, i, bytes(r)) for t, r in zip(self.t_ns[rows].tolist(), body, strict=True)]
        for i, times, payload in self.other:
            out += [(int(t), 1, i, p) for t, p in zip(np.asarray(times).tolist(), _payloads(payload), strict=True)]
        out.sort(key=lambda m: m[:3])
        return [(t, i, p) for t, _, i, p in out]


def _payloads(payload: Any) -> list[bytes]:
    if isinstance(payload, tuple):  # (flat bytes, lengths)
        flat, lengths = payload
        ends = np.cumsum(lengths)
        return [bytes(flat[e - n:e]) for e, n in zip(ends.tolist(), np.asarray(lengths).tolist(), strict=True)]
    if isinstance(payload, np.ndarray):
        return [bytes(r) for r in payload]
    return list(payload)


class TopicSet:
    """The topics of one run (rate 0: left out) with their decimation and the stream carry.

    A run of several IMU instances (``info.imus``, two or more): each instance's own topics
    under ``/imu/<name>/`` (its messages in frame ``imu_link`` when it is on the gimbal,
    ``<name>_imu_link`` when fixed to the airframe), and the truth of the vehicle and the gimbal
    (``/tf``, ``/platform/*``, ``/gimbal/*``, ``/gnss/fix``) once, from the first gimbal
    instance (the first instance when none is on the gimbal); ``encode_set`` takes one block
    per instance."""

    def __init__(self, info: Any, options: ProfileOptions) -> None:
        self.info = info
        imus = list(getattr(info, "imus", None) or [])
        self.infos: dict[str, Any] = {inf.imu_name: inf for inf in imus} if len(imus) > 1 else {}
        self.primary = imus[0].imu_name if self.infos else ""
        self.truth = next((inf.imu_name for inf in imus if inf.imu.get("mount") != "body"), self.primary)
        self.topics: list[tuple[Topic, _Decimator]] = []
        self.owners: list[str | None] = []  # the instance each topic's messages come from
        for topic, owner in self._owned_topics(options):
            rate = None if topic.rate_option is None else options.rates[topic.rate_option]
            if rate != 0:
                rate_hz = (info if owner is None else self.infos[owner]).imu_rate_hz
                self.topics.append((topic, _Decimator(rate, rate_hz)))
                self.owners.append(owner)
        self.state = StreamState()
        self.states = {name: StreamState() for name in self.infos}

    def _owned_topics(self, options: ProfileOptions) -> list[tuple[Topic, str | None]]:
        if not self.infos:
            return [(t, None) for t in options.topics(self.info)]
        out: list[tuple[Topic, str | None]] = []
        for name, inf in self.infos.items():
            frame = f"{name}_imu_link" if inf.imu.get("mount") == "body" else IMU_FRAME
            for t in options.topics(inf, frame):
                if t.topic.startswith("/imu/"):
                    out.append((replace(t, topic=f"/imu/{name}/{t.topic[5:]}"), name))
                elif name == self.truth:
                    out.append((t, name))
        return out

    def encode(self, block: ImuChunk) -> Encoded:
        """The messages of every topic for ``block`` (advances the decimation and carry)."""
        if self.infos:
            return self.encode_set([block])
        d = Derived(block, self.info, self.state)
        out = Encoded(d.t_ns, [], [])
        for i, (topic, dec) in enumerate(self.topics):
            _add(out, i, topic, dec, d, None)
        d.remember()
        return out

    def encode_set(self, blocks: list[ImuChunk]) -> Encoded:
        """The messages of one stretch of several instances (one block each, named by
        ``ImuChunk.name``), stamped on the union of their sample times."""
        if not self.infos:
            if len(blocks) != 1:
                raise ValueError("a TopicSet of one IMU encodes one block at a time")
            return self.encode(blocks[0])
        derived: dict[str, Derived] = {}
        # one map frame for the file, anchored at the first platform position of the truth's instance
        for c in sorted(blocks, key=lambda c: c.name != self.truth):
            state = self.states.get(c.name)
            if state is None:
                raise ValueError(f"IMU {c.name!r} was not announced at open()")
            if state.map is None:
                state.map = next((s.map for s in self.states.values() if s.map is not None), None)
            derived[c.name] = Derived(c, self.infos[c.name], state)
        t_all = np.unique(np.concatenate([d.t_ns for d in derived.values()]))
        out = Encoded(t_all, [], [])
        for i, ((topic, dec), owner) in enumerate(zip(self.topics, self.owners, strict=True)):
            d = derived.get(owner or "")
            if d is not None:
                _add(out, i, topic, dec, d, t_all)
        for d in derived.values():
            d.remember()
        return out

    def samples_of(self, blocks: list[ImuChunk]) -> ImuChunk | None:
        """The block of the run's first instance (what a file counts as its IMU samples)."""
        if not self.infos:
            return blocks[0] if blocks else None
        return next((c for c in blocks if c.name == self.primary), None)


def _add(out: Encoded, i: int, topic: Topic, dec: _Decimator, d: Derived, t_all: Array | None) -> None:
    """Topic ``i``'s messages of block ``d`` into ``out``: its decimated (or selected) rows,
    encoded; ``t_all``: the times ``out`` is stamped on when they are not ``d``'s own."""
    sel = dec.select(d.t_ns)  # advances the decimation state in any case
    if topic.select is not None:
        rows = topic.select(d)
        if rows is not None:
            sel = rows
    if sel.shape[0] == 0:
        return
    if topic.fixed:
        rows_out = sel if t_all is None else np.searchsorted(t_all, d.t_ns[sel])
        out.fixed.append((i, rows_out, topic.encode(d, sel)))
    else:
        out.other.append((i, d.t_ns[sel], topic.encode(d, sel)))


class PieceBuffer:
    """Gathers the small pieces of a paced stream (one sample per release) into blocks.

    ``add(chunk)`` returns the held samples as one chunk when ``due(t_first_ns, t_last_ns)``
    says so (or the segment changes: the previous segment's samples come out first, the new
    chunk is held), else None; ``drain()`` returns whatever is held."""

    def __init__(self, due: Callable[[int, int], bool]) -> None:
        self._due = due
        self._held: list[ImuChunk] = []
        self._n = 0

    def add(self, chunk: ImuChunk) -> list[ImuChunk]:
        """Hold ``chunk``; the blocks that are due now (none, one, or two at a segment change)."""
        out: list[ImuChunk | None] = []
        if self._held and chunk.segment != self._held[0].segment:
            out.append(self.drain())
        self._held.append(chunk)
        self._n += len(chunk)
        first = self._held[0]
        t0 = int(first.t0_ns) + int(round(float(first.t_s[0]) * 1e9))
        t1 = int(chunk.t0_ns) + int(round(float(chunk.t_s[-1]) * 1e9))
        if self._n >= BLOCK_SAMPLES or self._due(t0, t1):
            out.append(self.drain())
        return [c for c in out if c is not None]

    def drain(self) -> ImuChunk | None:
        """The held samples as one chunk (None when nothing is held)."""
        held, self._held, self._n = self._held, [], 0
        if not held:
            return None
        return held[0] if len(held) == 1 else concat_chunks(held)


def blocks(chunk: ImuChunk) -> list[ImuChunk]:
    """``chunk`` in pieces of at most BLOCK_SAMPLES samples."""
    n = len(chunk)
    if n <= BLOCK_SAMPLES:
        return [chunk]
    return [chunk.take(slice(s, min(n, s + BLOCK_SAMPLES))) for s in range(0, n, BLOCK_SAMPLES)]


def set_blocks(chunks: list[ImuChunk]) -> list[list[ImuChunk]]:
    """One stretch of several instances (``chunks``, one each) in pieces of at most
    BLOCK_SAMPLES distinct sample times, cut at the same times in every instance."""
    if max((len(c) for c in chunks), default=0) <= BLOCK_SAMPLES:
        return [chunks]
    t_all = np.unique(np.concatenate([c.t_s for c in chunks]))
    out: list[list[ImuChunk]] = []
    lo = -np.inf
    for hi in [*t_all[BLOCK_SAMPLES - 1::BLOCK_SAMPLES].tolist(), np.inf]:
        part = []
        for c in chunks:
            i, j = np.searchsorted(c.t_s, lo, side="right"), np.searchsorted(c.t_s, hi, side="right")
            if j > i:
                part.append(c.take(slice(int(i), int(j))))
        if part:
            out.append(part)
        lo = hi
    return out
