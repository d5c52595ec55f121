"""A small, deterministic MCAP writer that takes whole batches of messages as numpy arrays.

It writes the MCAP format (https://mcap.dev/spec) directly: header, schemas, channels and
metadata in the data section, then chunks (zstd, lz4 or uncompressed) each followed by its
message indexes; ``finish`` writes the data end record, a summary (schemas, channels,
statistics, chunk and metadata indexes), summary offsets, footer and closing magic.

Why not ``mcap.writer.Writer``: it takes one message per Python call (several µs each), which
caps a 400 Hz run with several topics far below our throughput target. Here a batch of many
messages from several channels is merged into log-time order, framed and indexed with a few
numpy operations. Nothing depends on the wall clock, so equal input gives equal bytes.

Crash safety: every record group is built in memory and written with one ``write``, then
handed to the operating system (``flush``; with ``sync`` also ``fsync``), so after a SIGKILL
(or, with ``sync``, a power loss) the file holds the header, schemas, channels and metadata
and every chunk closed so far: ``agisim-replay recover`` rebuilds an indexed file from them.
``chunk_ns`` bounds a chunk in log time (chunks never span a multiple of ``chunk_ns``: a paced
run loses at most that much). The offset and CRC of the last complete group are kept, so
``finish`` after an interruption (even one that hit in the middle of a ``write``) first
truncates back to that point.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

#: Bytes of a Message record before its data: opcode, length, channel, sequence, 2 times.
MESSAGE_HEADER_SIZE = 1 + 8 + 2 + 4 + 8 + 8

_MSG_HEADER_FIELDS: dict[str, list[Any]] = {
    "names": ["op", "len", "channel", "seq", "log", "pub"],
    "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"],
    "offsets": [0, 1, 9, 11, 15, 23],
}


def _header_dtype(record_size: int) -> np.dtype[Any]:
    """The Message-record header fields seen through rows of ``record_size`` bytes."""
    return np.dtype({**_MSG_HEADER_FIELDS, "itemsize": record_size})  # type: ignore[call-overload,no-any-return]


_MSG_HEADER_DTYPE = _header_dtype(MESSAGE_HEADER_SIZE)


def _str(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def _bytes32(b: bytes) -> bytes:
    return struct.pack("<I", len(b)) + b


def _str_map(d: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(d[k]) for k in sorted(d))
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _compressor(name: str) -> Any:
    if name == "zstd":
        import zstandard

        # level 1: measured ~1.5x faster than 3 on our messages, same ratio
        c = zstandard.ZstdCompressor(level=1, write_content_size=True, write_checksum=False)
        return c.compress
    if name == "lz4":
        import lz4.frame

        return lambda data: lz4.frame.compress(data, compression_level=0, content_checksum=False)
    if name in ("", "none"):
        return None
    raise ValueError(f"unknown MCAP compression {name!r} (zstd, lz4, none)")


@dataclass
class MessageBatch:
    """Messages of one channel: ``log_time_ns`` (n,) int64 and the payloads: a fixed-size
    ``(n, size)`` uint8 array, a list of n ``bytes``, or ``(flat uint8, lengths (n,))``."""

    channel_id: int
    log_time_ns: np.ndarray
    payload: Any


@dataclass
class _Pending:
    records: list[np.ndarray] = field(default_factory=list)
    channel: list[np.ndarray] = field(default_factory=list)
    log_time: list[np.ndarray] = field(default_factory=list)
    offset: list[np.ndarray] = field(default_factory=list)
    nbytes: int = 0


class McapFileWriter:
    """Writes one MCAP file to the binary stream ``out`` (positioned at 0).

    ``profile`` is the header profile (``"ros2"`` or ``""``); ``library`` a fixed identifier
    (no wall clock, no host names); ``compression`` ``zstd``/``lz4``/``none``; chunks close once
    they hold at least ``chunk_bytes`` uncompressed bytes, and (``chunk_ns`` > 0) at every
    multiple of ``chunk_ns`` of the log time: a chunk is written as soon as the first message
    of the next time slot arrives. ``sync``: ``os.fsync`` after every write (survives a power
    loss, not just a killed process).
    """

    def __init__(
        self,
        out: IO[bytes],
        *,
        profile: str,
        library: str,
        compression: str = "zstd",
        chunk_bytes: int = 1 << 20,
        chunk_ns: int = 0,
        sync: bool = False,
    ) -> None:
        self._out = out
        self._profile = profile
        self._library = library
        self._compression = "" if compression == "none" else compression
        self._compress = _compressor(compression)
        self._chunk_bytes = int(chunk_bytes)
        self._chunk_ns = int(chunk_ns)
        self._sync = bool(sync)
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._seq: dict[int, int] = {}
        self._counts: dict[int, int] = {}
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._message_count = 0
        self._metadata_count = 0
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._pending = _Pending()
        # position and CRC (of everything written) after the last complete record group
        self._good_offset = 0
        self._crc = 0
        self._finished = False

    # ------------------------------------------------------------------ low level
    def _emit(self, data: bytes) -> None:
        """Write one complete group of records at the end of the last complete group (so a torn
        earlier write is overwritten); advance the good offset only once written."""
        if self._out.tell() != self._good_offset:
            self._out.seek(self._good_offset)
        self._out.write(data)
        self._out.flush()  # to the OS: a killed process keeps what was written
        if self._sync:
            os.fsync(self._out.fileno())
        self._crc = zlib.crc32(data, self._crc)
        self._good_offset += len(data)

    def start(self) -> None:
        self._emit(MAGIC + _record(OP_HEADER, _str(self._profile) + _str(self._library)))

    @property
    def bytes_written(self) -> int:
        return self._good_offset

    # ------------------------------------------------------------------ definitions
    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema (written at once, outside chunks); returns its id (from 1)."""
        key = (name, encoding, data)
        if key in self._schema_ids:
            return self._schema_ids[key]
        sid = len(self._schemas) + 1
        rec = _record(OP_SCHEMA, struct.pack("<H", sid) + _str(name) + _str(encoding) + _bytes32(data))
        self._emit(rec)
        self._schemas.append(rec)
        self._schema_ids[key] = sid
        return sid

    def add_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        """Register a channel; returns its id (from 1)."""
        cid = len(self._channels) + 1
        rec = _record(
            OP_CHANNEL,
            struct.pack("<HH", cid, schema_id) + _str(topic) + _str(message_encoding) + _str_map(metadata or {}),
        )
        self._emit(rec)
        self._channels.append(rec)
        self._seq[cid] = 0
        self._counts[cid] = 0
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record (closes the chunk in progress first, so it keeps its place)."""
        self.flush()
        offset = self._good_offset
        rec = _record(OP_METADATA, _str(name) + _str_map(data))
        self._emit(rec)
        self._metadata_count += 1
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, struct.pack("<QQ", offset, len(rec)) + _str(name)))

    # ------------------------------------------------------------------ messages
    def add_batches(self, batches: list[MessageBatch], defer: bool = False) -> None:
        """Add messages of several channels, merged into log-time order (ties keep the order
        of ``batches``). Sequence numbers count per channel from 0. ``defer``: do not close
        chunks yet (more messages of the same stretch of time follow; call ``maybe_flush``)."""
        batches = [b for b in batches if len(b.log_time_ns)]
        if not batches:
            return
        heads, flats, lens, chans, times = [], [], [], [], []
        for b in batches:
            t = np.asarray(b.log_time_ns, dtype=np.int64)
            n = t.shape[0]
            if isinstance(b.payload, np.ndarray):
                rows = np.ascontiguousarray(b.payload, dtype=np.uint8)
                if rows.shape[0] != n:
                    raise ValueError("payload rows must match log times")
                flat = rows.reshape(-1)
                ln = np.full(n, rows.shape[1], dtype=np.int64)
            elif isinstance(b.payload, tuple):  # (flat bytes, lengths)
                flat = np.ascontiguousarray(b.payload[0], dtype=np.uint8).reshape(-1)
                ln = np.asarray(b.payload[1], dtype=np.int64)
                if ln.shape[0] != n or int(ln.sum()) != flat.shape[0]:
                    raise ValueError("payload lengths must match log times and bytes")
            else:
                if len(b.payload) != n:
                    raise ValueError("payload count must match log times")
                flat = np.frombuffer(b"".join(b.payload), dtype=np.uint8)
                ln = np.fromiter((len(x) for x in b.payload), dtype=np.int64, count=n)
            h = np.zeros(n, dtype=_MSG_HEADER_DTYPE)
            h["op"] = OP_MESSAGE
            h["len"] = ln + (MESSAGE_HEADER_SIZE - 9)
            h["channel"] = b.channel_id
            seq0 = self._seq[b.channel_id]
            h["seq"] = np.arange(seq0, seq0 + n, dtype=np.int64) & 0xFFFFFFFF
            h["log"] = t
            h["pub"] = t
            heads.append(h.view(np.uint8).reshape(-1))
            flats.append(flat)
            lens.append(ln)
            chans.append(np.full(n, b.channel_id, dtype=np.int64))
            times.append(t)
        head_all = np.concatenate(heads)
        flat_all = np.concatenate(flats)
        len_all = np.concatenate(lens)
        chan_all = np.concatenate(chans)
        time_all = np.concatenate(times)
        rank = np.concatenate([np.full(len(t), i) for i, t in enumerate(times)])
        m = time_all.shape[0]
        order = np.lexsort((np.arange(m), rank, time_all))
        # source: [all headers | all payloads]; output: header, payload, header, payload, ...
        poff = np.concatenate(([0], np.cumsum(len_all)[:-1]))
        seg_src = np.empty(2 * m, dtype=np.int64)
        seg_len = np.empty(2 * m, dtype=np.int64)
        seg_src[0::2] = order * MESSAGE_HEADER_SIZE
        seg_len[0::2] = MESSAGE_HEADER_SIZE
        seg_src[1::2] = head_all.shape[0] + poff[order]
        seg_len[1::2] = len_all[order]
        seg_out = np.concatenate(([0], np.cumsum(seg_len)[:-1]))
        total = int(seg_out[-1] + seg_len[-1])
        idx = np.repeat(seg_src - seg_out, seg_len) + np.arange(total, dtype=np.int64)
        records = np.concatenate((head_all, flat_all))[idx]
        # commit (one append, then counters), so an interrupt leaves a consistent state
        p = self._pending
        p.records.append(records)
        p.channel.append(chan_all[order])
        p.log_time.append(time_all[order])
        p.offset.append(seg_out[0::2] + p.nbytes)
        p.nbytes += total
        for b in batches:
            self._seq[b.channel_id] += len(b.log_time_ns)
            self._counts[b.channel_id] += len(b.log_time_ns)
        self._message_count += m
        lo, hi = int(time_all.min()), int(time_all.max())
        self._t_min = lo if self._t_min is None else min(self._t_min, lo)
        self._t_max = hi if self._t_max is None else max(self._t_max, hi)
        if not defer:
            self.maybe_flush()

    def add_sampled(self, t_ns: np.ndarray, parts: list[tuple[int, np.ndarray, np.ndarray]],
                    defer: bool = False) -> None:
        """Add fixed-size messages of several channels that are all stamped at sample times.

        ``t_ns`` (n,) are the sample times (non-decreasing); each part is ``(channel_id, rows,
        records)`` with ``rows`` (n_c,) increasing indices into ``t_ns`` and ``records``
        ``(n_c, MESSAGE_HEADER_SIZE + size_c)`` uint8 whose first MESSAGE_HEADER_SIZE bytes
        this method fills (a CdrEncoder with ``prefix=MESSAGE_HEADER_SIZE`` makes them). Output
        order: by sample, then by the order of ``parts`` — the same as ``add_batches``.

        ``defer`` as for ``add_batches``.

        Fast path: samples are grouped by the set of channels they carry; every group is one
        2-D array (its channels' records side by side), and the chunk is the concatenation of
        runs of consecutive samples of one group, so bytes move in large blocks.
        """
        parts = [p for p in parts if len(p[1])]
        if not parts:
            return
        t_ns = np.asarray(t_ns, dtype=np.int64)
        n = t_ns.shape[0]
        n_ch = len(parts)
        if n_ch > 62:
            raise ValueError("too many channels for add_sampled")
        code = np.zeros(n, dtype=np.int64)
        for j, (cid, rows, rec) in enumerate(parts):
            rows = np.asarray(rows)
            m = rows.shape[0]
            if rec.dtype != np.uint8 or not rec.flags.c_contiguous:
                raise ValueError("records must be C-contiguous uint8 rows")
            hv = rec.reshape(-1).view(_header_dtype(rec.shape[1]))
            hv["op"] = OP_MESSAGE
            hv["len"] = rec.shape[1] - 9
            hv["channel"] = cid
            seq0 = self._seq[cid]
            hv["seq"] = np.arange(seq0, seq0 + m, dtype=np.int64) & 0xFFFFFFFF
            hv["log"] = t_ns[rows]
            hv["pub"] = t_ns[rows]
            code[rows] |= np.int64(1) << j
        present = code != 0
        ks = np.nonzero(present)[0]
        codes = code[ks]
        patterns, inv = np.unique(codes, return_inverse=True)
        # per pattern: its rows (records of its channels side by side) and row size
        blocks: list[np.ndarray] = []
        inner: list[list[tuple[int, int]]] = []  # (part index, byte offset in the row)
        sizes = np.zeros(len(patterns), dtype=np.int64)
        for pi, pat in enumerate(patterns.tolist()):
            kp = ks[inv == pi]
            cols, off, lay = [], 0, []
            for j, (_cid, rows, rec) in enumerate(parts):
                if pat >> j & 1:
                    pos = np.searchsorted(rows, kp)
                    cols.append(rec[pos])
                    lay.append((j, off))
                    off += rec.shape[1]
            blocks.append(np.concatenate(cols, axis=1) if len(cols) > 1 else cols[0])
            inner.append(lay)
            sizes[pi] = off
        row_size = sizes[inv]
        row_out = np.concatenate(([0], np.cumsum(row_size)[:-1]))
        # runs of consecutive samples with one pattern
        brk = np.nonzero(np.diff(inv))[0] + 1
        starts = np.concatenate(([0], brk))
        ends = np.concatenate((brk, [len(ks)]))
        rank = np.empty(len(ks), dtype=np.int64)  # index of each sample within its pattern
        for pi in range(len(patterns)):
            sel = inv == pi
            rank[sel] = np.arange(int(sel.sum()))
        pieces = [
            blocks[p][r0 : r0 + (e - s)].reshape(-1)
            for p, r0, s, e in zip(
                inv[starts].tolist(),
                rank[starts].tolist(),
                starts.tolist(),
                ends.tolist(),
                strict=True,
            )
        ]
        records = np.concatenate(pieces) if len(pieces) > 1 else pieces[0].copy()
        total = int(records.shape[0])
        # message index entries: (channel, log time, offset), in output order
        m_chan, m_time, m_off = [], [], []
        for pi in range(len(patterns)):
            sel = np.nonzero(inv == pi)[0]
            for j, off in inner[pi]:
                m_chan.append(np.full(sel.shape[0], parts[j][0], dtype=np.int64))
                m_time.append(t_ns[ks[sel]])
                m_off.append(row_out[sel] + off)
        chan_all = np.concatenate(m_chan)
        time_all = np.concatenate(m_time)
        off_all = np.concatenate(m_off)
        order = np.argsort(off_all, kind="stable")
        p = self._pending
        p.records.append(records)
        p.channel.append(chan_all[order])
        p.log_time.append(time_all[order])
        p.offset.append(off_all[order] + p.nbytes)
        p.nbytes += total
        m_total = 0
        for cid, rows, _rec in parts:
            self._seq[cid] += len(rows)
            self._counts[cid] += len(rows)
            m_total += len(rows)
        self._message_count += m_total
        lo, hi = int(t_ns[ks].min()), int(t_ns[ks].max())
        self._t_min = lo if self._t_min is None else min(self._t_min, lo)
        self._t_max = hi if self._t_max is None else max(self._t_max, hi)
        if not defer:
            self.maybe_flush()

    def maybe_flush(self) -> None:
        """Close the chunks that are due: ``chunk_bytes`` reached, or a ``chunk_ns`` slot ended."""
        p = self._pending
        if p.nbytes >= self._chunk_bytes:
            self.flush(final=False)
        elif self._chunk_ns and p.log_time:
            first = min(int(t.min()) for t in p.log_time)
            last = max(int(t.max()) for t in p.log_time)
            if first // self._chunk_ns != last // self._chunk_ns:  # a time slot is complete
                self.flush(final=False)

    def flush(self, final: bool = True) -> None:
        """Write the pending messages as chunks of about ``chunk_bytes`` (cut at message
        boundaries and, with ``chunk_ns``, where the log time enters a new slot), each followed
        by its message indexes, in one write. ``final=False`` (with ``chunk_ns``) keeps the
        messages of the last, possibly incomplete, time slot pending."""
        p = self._pending
        if not p.records:
            return
        data_all = np.concatenate(p.records) if len(p.records) > 1 else p.records[0]
        chan = np.concatenate(p.channel)
        ltime = np.concatenate(p.log_time)
        offs = np.concatenate(p.offset)
        total = int(data_all.shape[0])
        if ltime.shape[0] > 1 and bool(np.any(ltime[1:] < ltime[:-1])):
            # several adds of one stretch of time (sampled topics, then the few others): merge
            # them into log-time order (stable: ties keep the order they were added in), moving
            # the bytes in runs of messages that stay consecutive
            order = np.argsort(ltime, kind="stable")
            size = np.diff(np.append(offs, total))
            brk = np.concatenate(([0], np.nonzero(np.diff(order) != 1)[0] + 1, [len(order)]))
            data_all = np.concatenate([data_all[offs[order[a]]:offs[order[b - 1]] + size[order[b - 1]]]
                                       for a, b in zip(brk[:-1].tolist(), brk[1:].tolist(), strict=True)])
            offs = np.concatenate(([0], np.cumsum(size[order])[:-1]))
            chan, ltime = chan[order], ltime[order]
        keep = len(offs)  # messages written now: [0, keep)
        if self._chunk_ns:
            # a chunk per time slot; a slot larger than chunk_bytes is cut every chunk_bytes
            # counted from the slot's first message
            slot = np.floor_divide(ltime, self._chunk_ns)
            first = np.concatenate(([0], np.nonzero(slot[1:] != slot[:-1])[0] + 1))
            base = offs[first][np.cumsum(np.isin(np.arange(len(offs)), first)) - 1]
            piece = slot * (total // self._chunk_bytes + 2) + (offs - base) // self._chunk_bytes
            cut_list = [np.nonzero(piece[1:] != piece[:-1])[0] + 1]
            if not final:
                keep = int(np.searchsorted(slot, slot[-1]))  # first message of the last slot
                if keep == 0:  # one slot so far: wait for its end, unless it outgrew chunk_bytes
                    if total < self._chunk_bytes:
                        return
                    keep = len(offs)
        else:
            cut_list = [np.searchsorted(offs, np.arange(self._chunk_bytes, total, self._chunk_bytes))]
        cuts = np.unique(np.concatenate(cut_list))
        bounds = [0, *[int(c) for c in cuts if 0 < c < keep], keep]
        end = int(offs[keep]) if keep < len(offs) else total
        out: list[bytes] = []
        indexes: list[bytes] = []
        pos = self._good_offset
        for m0, m1 in zip(bounds[:-1], bounds[1:], strict=True):
            b0 = int(offs[m0])
            b1 = int(offs[m1]) if m1 < len(offs) else total
            view = memoryview(data_all[b0:b1])  # type: ignore[arg-type]
            blob, index = self._chunk_bytes_at(pos, view, chan[m0:m1], ltime[m0:m1], offs[m0:m1] - b0)
            out.append(blob)
            indexes.append(index)
            pos += len(blob)
        self._emit(b"".join(out))
        self._chunk_indexes.extend(indexes)
        rest = _Pending()
        if keep < len(offs):
            rest.records.append(data_all[end:].copy())
            rest.channel.append(chan[keep:])
            rest.log_time.append(ltime[keep:])
            rest.offset.append(offs[keep:] - end)
            rest.nbytes = total - end
        self._pending = rest

    def _chunk_bytes_at(
        self,
        chunk_start: int,
        data: memoryview,
        chan: np.ndarray,
        ltime: np.ndarray,
        offs: np.ndarray,
    ) -> tuple[bytes, bytes]:
        """(Chunk record + its message indexes, the chunk index record) for a chunk starting at
        file offset ``chunk_start``."""
        t0, t1 = int(ltime.min()), int(ltime.max())
        size = data.nbytes
        body = self._compress(data) if self._compress else bytes(data)
        chunk = _record(
            OP_CHUNK,
            struct.pack("<QQQI", t0, t1, size, zlib.crc32(data))
            + _str(self._compression)
            + struct.pack("<Q", len(body))
            + body,
        )
        idx_parts: list[bytes] = []
        idx_offsets: dict[int, int] = {}
        pos = chunk_start + len(chunk)
        # one message index per channel (channels in increasing id, entries in chunk order)
        order = np.argsort(chan, kind="stable")
        entries = np.empty((len(order), 2), dtype="<u8")
        entries[:, 0] = ltime[order]
        entries[:, 1] = offs[order]
        ch_sorted = chan[order]
        starts = np.concatenate(([0], np.nonzero(ch_sorted[1:] != ch_sorted[:-1])[0] + 1))
        ends = np.append(starts[1:], len(order))
        for cid, a, b in zip(ch_sorted[starts].tolist(), starts.tolist(), ends.tolist(), strict=True):
            block = entries[a:b]
            rec = _record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, block.nbytes) + block.tobytes())
            idx_offsets[cid] = pos
            pos += len(rec)
            idx_parts.append(rec)
        index_blob = b"".join(idx_parts)
        offsets_map = b"".join(struct.pack("<HQ", c, o) for c, o in idx_offsets.items())
        chunk_index = _record(
            OP_CHUNK_INDEX,
            struct.pack("<QQQQ", t0, t1, chunk_start, len(chunk))
            + struct.pack("<I", len(offsets_map))
            + offsets_map
            + struct.pack("<Q", len(index_blob))
            + _str(self._compression)
            + struct.pack("<QQ", len(body), size),
        )
        return chunk + index_blob, chunk_index

    # ------------------------------------------------------------------ finish
    def recover(self) -> None:
        """Cut the stream back to the end of the last complete record group (after an
        interruption in the middle of a ``write``); harmless otherwise."""
        self._out.seek(self._good_offset)
        self._out.truncate()

    def finish(self) -> None:
        """Flush, then write data end, summary, summary offsets, footer and magic.

        Safe after an interruption: the stream is first cut back to the last complete record
        group. Pending (already framed) messages are written as a last chunk."""
        if self._finished:
            return
        self.recover()
        self.flush()
        self._emit(_record(OP_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._good_offset
        groups: list[tuple[int, bytes]] = [
            (OP_SCHEMA, b"".join(self._schemas)),
            (OP_CHANNEL, b"".join(self._channels)),
            (OP_STATISTICS, _record(OP_STATISTICS, self._statistics())),
            (OP_CHUNK_INDEX, b"".join(self._chunk_indexes)),
            (OP_METADATA_INDEX, b"".join(self._metadata_indexes)),
        ]
        summary = b""
        offsets = b""
        for op, blob in groups:
            if not blob:
                continue
            offsets += _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, summary_start + len(summary), len(blob)))
            summary += blob
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._out.write(summary + footer_head + struct.pack("<I", crc) + MAGIC)
        self._out.flush()
        self._finished = True

    def _statistics(self) -> bytes:
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self._counts.items()))
        return (
            struct.pack(
                "<QHIIIIQQ",
                self._message_count,
                len(self._schemas),
                len(self._channels),
                0,
                self._metadata_count,
                len(self._chunk_indexes),
                self._t_min or 0,
                self._t_max or 0,
            )
            + struct.pack("<I", len(counts))
            + counts
        )
