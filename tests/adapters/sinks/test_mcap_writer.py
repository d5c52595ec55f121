"""The numpy MCAP writer: read back by the reference reader (indexed and streaming, CRCs on),
both framing paths give the same bytes, interruption recovery."""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

mcap_reader = pytest.importorskip("mcap.reader")

from agisim_replay.adapters.sinks.mcap_writer import (  # noqa: E402
    MESSAGE_HEADER_SIZE,
    McapFileWriter,
    MessageBatch,
)
from mcap.records import Message  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402


def new_writer(buf, compression="zstd", chunk_bytes=4096, chunk_ns=0):
    w = McapFileWriter(
        buf, profile="test", library="lib", compression=compression, chunk_bytes=chunk_bytes, chunk_ns=chunk_ns
    )
    w.start()
    sid = w.add_schema("S", "jsonschema", b"{}")
    return w, [w.add_channel(f"/c{i}", "json", sid) for i in range(3)]


def read_back(data):
    reader = mcap_reader.make_reader(io.BytesIO(data))
    indexed = [
        (ch.topic, m.log_time, m.sequence, m.data)
        for _s, ch, m in reader.iter_messages(log_time_order=True)
    ]
    summary = reader.get_summary()
    streamed = [
        (m.channel_id, m.log_time, m.sequence, m.data)
        for m in StreamReader(io.BytesIO(data), validate_crcs=True).records
        if isinstance(m, Message)
    ]
    return indexed, streamed, summary


def make_sample_plan(rng, n, sizes):
    """Sample times and, per channel, the rows it publishes and fixed-size payloads."""
    t = np.cumsum(rng.integers(1, 5, n)).astype(np.int64) * 1000
    plan = []
    for c, size in enumerate(sizes):
        rows = np.nonzero(rng.random(n) < (1.0, 0.5, 0.1)[c])[0]
        payload = rng.integers(0, 256, (rows.shape[0], size), dtype=np.uint8)
        plan.append((rows, payload))
    return t, plan


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 300),
    compression=st.sampled_from(["zstd", "lz4", "none"]),
)
def test_sampled_and_batch_paths_write_identical_files(seed, n, compression):
    rng = np.random.default_rng(seed)
    t, plan = make_sample_plan(rng, n, (37, 11, 203))
    a, b = io.BytesIO(), io.BytesIO()
    wa, ca = new_writer(a, compression)
    wb, cb = new_writer(b, compression)
    half = n // 2
    for lo, hi in ((0, half), (half, n)):  # two writes: sequence numbers carry over
        parts, batches = [], []
        for cid, (rows, payload) in zip(ca, plan, strict=True):
            sel = (rows >= lo) & (rows < hi)
            rec = np.empty((int(sel.sum()), MESSAGE_HEADER_SIZE + payload.shape[1]), np.uint8)
            rec[:, MESSAGE_HEADER_SIZE:] = payload[sel]
            parts.append((cid, rows[sel] - lo, rec))
            batches.append(MessageBatch(cid, t[rows[sel]], list(map(bytes, payload[sel]))))
        wa.add_sampled(t[lo:hi], parts)
        wb.add_batches(batches)
    wa.finish()
    wb.finish()
    assert a.getvalue() == b.getvalue()
    indexed, streamed, summary = read_back(a.getvalue())
    expect = sorted(
        (
            (int(t[r]), c, k, bytes(p))
            for c, (rows, payload) in enumerate(plan)
            for k, (r, p) in enumerate(zip(rows, payload, strict=True))
        ),
        key=lambda x: (x[0], x[1]),
    )
    assert [(m[0], m[1], m[2], m[3]) for m in streamed] == [
        (c + 1, tt, k, p) for tt, c, k, p in expect
    ]
    assert [(m[1], m[3]) for m in indexed] == [(tt, p) for tt, _c, _k, p in expect]
    assert summary.statistics.message_count == len(expect)
    total = sum(len(rows) for rows, _ in plan)
    assert sum(summary.statistics.channel_message_counts.values()) == total


def test_chunks_are_cut_near_chunk_bytes():
    buf = io.BytesIO()
    w, (c0, c1, _) = new_writer(buf, "none", chunk_bytes=10_000)
    t = np.arange(1000, dtype=np.int64)
    w.add_batches([MessageBatch(c0, t, [b"x" * 100] * 1000)])
    w.finish()
    _, _, summary = read_back(buf.getvalue())
    sizes = [c.uncompressed_size for c in summary.chunk_indexes]
    # 131-byte records: every chunk but the last holds 10_000 +- one record
    assert all(abs(s - 10_000) <= 131 for s in sizes[:-1]) and sum(sizes) == 1000 * 131
    starts = [c.message_start_time for c in summary.chunk_indexes]
    assert starts == sorted(starts)


def test_finish_recovers_from_a_torn_write():
    buf = io.BytesIO()
    w, (c0, _, _) = new_writer(buf)
    w.add_batches([MessageBatch(c0, np.arange(10, dtype=np.int64), [b"{}"] * 10)])
    w.flush()
    buf.write(b"\x06garbage that a killed write left behind")
    w.add_batches([MessageBatch(c0, np.arange(10, 20, dtype=np.int64), [b"{}"] * 10)])
    w.flush()  # the next group lands where the torn one began
    buf.write(b"\x06more garbage")
    w.finish()
    indexed, streamed, summary = read_back(buf.getvalue())
    assert [m[1] for m in indexed] == list(range(20)) and len(streamed) == 20


def test_unknown_compression_is_rejected():
    with pytest.raises(ValueError, match="compression"):
        McapFileWriter(io.BytesIO(), profile="", library="", compression="gzip")


@pytest.mark.parametrize("step", [1, 7, 1000])
def test_chunks_bounded_in_time_and_written_as_each_slot_ends(step):
    """chunk_ns: no chunk spans a multiple of chunk_ns of log time, whatever the size of the
    writes; a slot's chunk is on disk once the first message of the next slot arrives."""
    buf = io.BytesIO()
    w, (c0, c1, _) = new_writer(buf, "zstd", chunk_bytes=1 << 20, chunk_ns=250)
    t = np.arange(0, 1000, 4, dtype=np.int64)  # 250 messages per channel over 0..996 ns
    for lo in range(0, len(t), step):
        part = t[lo:lo + step]
        w.add_batches([MessageBatch(c0, part, [b"a" * 30] * len(part)), MessageBatch(c1, part, [b"b" * 5] * len(part))])
        written = read_stream_chunks(buf.getvalue())
        # every message of every slot that has ended is already in a complete chunk on "disk"
        assert written == 2 * int(np.sum(t < (int(part[-1]) // 250) * 250))
    w.finish()
    _, _, summary = read_back(buf.getvalue())
    spans = [(c.message_start_time // 250, c.message_end_time // 250) for c in summary.chunk_indexes]
    assert all(a == b for a, b in spans) and sorted({a for a, _ in spans}) == [0, 1, 2, 3]
    assert summary.statistics.message_count == 500


def read_stream_chunks(data: bytes) -> int:
    """Messages in the complete chunks at the start of ``data`` (a file being written)."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    n = 0
    try:
        for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            n += isinstance(rec, Message)
    except EndOfFile:
        pass
    return n
