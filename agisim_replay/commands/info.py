"""Describe an output: MCAP topics, schemas, counts, rates, span, metadata; CSV/NPZ columns.

``agisim-replay info sim.mcap`` (or ``run.csv``, ``run.npz``) prints a human-readable summary;
``--json`` prints the same as one JSON document. An MCAP file without a summary section (an
unfinished ``*.partial``) is scanned record by record instead, and the report says so. For a
CSV or NPZ table: rows, rate, time span, segments, the column groups it holds and the ranges
of the signals, gimbal angles and errors.

A topic's rate is the one while it was being sent (:func:`rate_within_segments`): a gap, such as
the one between two replayed segments of a log, does not lower it. The message log times come
from the chunks' message indexes (no chunk is decompressed), or from the scan.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import struct
import sys
from typing import Any

import numpy as np

from ..errors import InputError

MAGIC = b"\x89MCAP0\r\n"
MESSAGE_INDEX_OPCODE = 0x07
#: Log times above this are taken as ns since the Unix epoch (after 1973); below, a stream
#: clock without a real epoch.
_EPOCH_MIN_NS = 100_000_000 * 1_000_000_000


EXAMPLE = 'agisim-replay info sim.mcap'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="output to describe: .mcap, .csv or .npz")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    parser.add_argument(
        "--full",
        action="store_true",
        help="print metadata values in full (default: cut at 120 characters)",
    )


def _time_text(t_ns: int | None) -> str:
    if t_ns is None:
        return "-"
    if t_ns >= _EPOCH_MIN_NS:
        stamp = _dt.datetime.fromtimestamp(t_ns // 1_000_000_000, tz=_dt.UTC)
        return f"{stamp:%Y-%m-%d %H:%M:%S}.{t_ns % 1_000_000_000:09d} UTC"
    return f"{t_ns / 1e9:.9f} s (stream clock)"


def _scan(f: Any) -> dict[str, Any]:
    """Count messages record by record (no summary): channels, counts, times."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    counts: dict[int, int] = {}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    times: dict[int, list[int]] = {}
    metadata: dict[str, dict[str, str]] = {}
    truncated = False
    try:
        for rec in StreamReader(f, skip_magic=False).records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                first.setdefault(rec.channel_id, rec.log_time)
                last[rec.channel_id] = rec.log_time
                times.setdefault(rec.channel_id, []).append(rec.log_time)
            elif isinstance(rec, Metadata):
                metadata[rec.name] = dict(rec.metadata)
    except Exception:  # noqa: BLE001 - a cut-off file ends in a broken record
        truncated = True
    return {
        "schemas": schemas,
        "channels": channels,
        "counts": counts,
        "first": first,
        "last": last,
        "times": times,
        "metadata": metadata,
        "truncated": truncated,
    }



#: a step between messages longer than this many median steps is a gap (a new segment)
GAP_STEPS = 3.0


def rate_within_segments(t_ns: np.ndarray) -> float | None:
    """Message rate (Hz) of a topic while it was being sent: its log times (ns) are cut into
    segments where a step exceeds :data:`GAP_STEPS` median steps, and the rate is the count
    over the duration summed over the segments ((n - 1) / span for a stream without gaps;
    a gap, e.g. between two replayed segments, neither counts as time nor lowers the rate).
    None for fewer than two messages or no time between them."""
    t = np.sort(np.asarray(t_ns, dtype=np.int64))
    if len(t) < 2:
        return None
    step = np.diff(t)
    pos = step[step > 0]
    if len(pos) == 0:
        return None
    inside = step <= GAP_STEPS * float(np.median(pos))
    span_s = float(np.sum(step[inside])) * 1e-9
    return float(np.sum(inside)) / span_s if span_s > 0 else None


def _index_log_times(f: Any, summary: Any) -> dict[int, np.ndarray] | None:
    """Log times (ns) of every message per channel from the chunks' message indexes (read
    without decompressing any chunk), or None when the file has no message indexes."""
    parts: dict[int, list[np.ndarray]] = {}
    for ci in summary.chunk_indexes:
        if not ci.message_index_offsets:
            return None
        for cid, offset in ci.message_index_offsets.items():
            f.seek(offset)
            opcode, _, _, nbytes = struct.unpack("<BQHI", f.read(15))
            if opcode != MESSAGE_INDEX_OPCODE:
                return None
            pairs = np.frombuffer(f.read(nbytes), dtype="<u8").reshape(-1, 2)
            parts.setdefault(cid, []).append(pairs[:, 0].astype(np.int64))
    return {cid: np.concatenate(v) for cid, v in parts.items()}


def _log_times(f: Any, summary: Any) -> dict[int, np.ndarray]:
    """Log times (ns) per channel: message indexes, else every message read in turn."""
    times = _index_log_times(f, summary)
    if times is not None:
        return times
    from mcap.reader import make_reader

    f.seek(0)
    lists: dict[int, list[int]] = {}
    for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
        lists.setdefault(channel.id, []).append(message.log_time)
    return {cid: np.asarray(v, dtype=np.int64) for cid, v in lists.items()}


def _topic_row(ch: Any, schema: Any, n: int, log_times_ns: np.ndarray) -> dict[str, Any]:
    """One topic line of the report: names, encodings, count and rate (within segments)."""
    return {
        "topic": ch.topic,
        "schema": schema.name if schema else "",
        "schema_encoding": schema.encoding if schema else "",
        "message_encoding": ch.message_encoding,
        "count": n,
        "rate_hz": rate_within_segments(log_times_ns),
    }

def describe_table(path: str) -> dict[str, Any]:
    """What ``info`` reports about a CSV or NPZ output, as plain data (JSON-able)."""
    import numpy as np

    from .run_output import load_run

    run = load_run(path)
    cols = run.columns
    t = run.t_s
    dt = float(np.median(np.diff(t))) if len(t) > 1 else float("nan")
    groups = {"signals": ["f_x", "w_x", "dv_x", "dth_x"], "truth": ["true_f_x", "imu_lat_rad", "plat_lat_rad"],
              "gimbal": ["pan_rad"], "gimbal command": ["gimbal_cmd_rad_pan"], "pointing error": ["pointing_error_rad"],
              "attitude error": ["attitude_error_rad_x"], "virtual GNSS": ["gnss_valid"]}
    have = [g for g, names in groups.items() if all(n in cols for n in names)]

    def rng(x: Any) -> list[float] | None:
        x = np.asarray(x, dtype=float)
        x = x[np.isfinite(x)]
        return [float(x.min()), float(x.max())] if x.size else None

    out: dict[str, Any] = {
        "file": path, "size_bytes": os.path.getsize(path), "format": run.kind, "rows": int(len(t)),
        "columns": len([k for k in cols if k not in ("t0_ns",)]), "column_groups": have,
        "start_s": round(float(t[0] - dt), 9) + 0.0 if len(t) else None, "end_s": float(t[-1]) if len(t) else None,
        "rate_hz": 1.0 / dt if dt > 0 else None,
        "segments": int(len(np.unique(run.segment))) if run.segment is not None and len(run.segment) else 1,
        "t0_ns": int(cols["t0_ns"]) if "t0_ns" in cols else None,
        "ranges": {"|f| [m/s²]": rng(np.linalg.norm(run.f, axis=1)), "|ω| [rad/s]": rng(np.linalg.norm(run.w, axis=1)),
                   "height [m]": rng(cols["plat_h_m"])},
    }
    if run.gimbal_rad is not None:
        for j, ax in enumerate(("pan", "tilt", "roll")):
            out["ranges"][f"gimbal {ax} [deg]"] = rng(np.degrees(run.gimbal_rad[:, j]))
    if run.pointing_error_rad is not None:
        pe = np.asarray(run.pointing_error_rad, float)
        out["pointing_error_rad"] = {"rms": float(np.sqrt(np.nanmean(pe**2))), "max": float(np.nanmax(pe))}
    return out


def render_table(d: dict[str, Any]) -> str:
    """Human-readable text of ``describe_table``'s result."""
    lines = [f"file:      {d['file']} ({d['size_bytes'] / 1e6:.2f} MB, {d['format'].upper()})"]
    if d["rows"]:
        lines.append(f"rows:      {d['rows']} at {d['rate_hz']:.6g} Hz, t = {d['start_s']:.3f}–{d['end_s']:.3f} s "
                     f"({d['end_s'] - d['start_s']:.3f} s), {d['segments']} segment{'s' if d['segments'] > 1 else ''}")
    else:
        lines.append("rows:      0")
    lines.append(f"columns:   {d['columns']} ({', '.join(d['column_groups'])})")
    lines.append("ranges:")
    for name, r in d["ranges"].items():
        lines.append(f"  {name:18s} " + ("-" if r is None else f"{r[0]:.6g} … {r[1]:.6g}"))
    if "pointing_error_rad" in d:
        pe = d["pointing_error_rad"]
        lines.append(f"pointing error: RMS {pe['rms']:.3g} rad, max {pe['max']:.3g} rad")
    return "\n".join(lines)


def describe(path: str) -> dict[str, Any]:
    """Everything ``info`` reports about ``path``, as plain data (JSON-able)."""
    if path.lower().endswith((".csv", ".npz")):
        return describe_table(path)
    try:
        size = os.path.getsize(path)
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as err:
        raise InputError(f"cannot read {path}: {err.strerror or err}") from err
    with f:
        if f.read(8) != MAGIC:
            raise InputError(f"{path} is not an MCAP file (bad magic)")
        f.seek(0)
        from mcap.reader import make_reader

        summary = None
        header = None
        try:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()} if summary else {}
        except Exception:  # noqa: BLE001 - no footer/summary: fall back to a scan
            summary = None
        out: dict[str, Any] = {
            "file": path,
            "size_bytes": size,
            "profile": header.profile if header else "",
            "library": header.library if header else "",
        }
        topics: list[dict[str, Any]] = []
        start: int | None
        end: int | None
        if summary is not None and summary.statistics is not None:
            st = summary.statistics
            start, end = st.message_start_time, st.message_end_time
            span = (end - start) * 1e-9 if st.message_count else 0.0
            times = _log_times(f, summary)
            for cid, ch in sorted(summary.channels.items()):
                topics.append(_topic_row(ch, summary.schemas.get(ch.schema_id),
                                         st.channel_message_counts.get(cid, 0), times.get(cid, np.zeros(0))))
            comp = sorted({c.compression or "none" for c in summary.chunk_indexes})
            out.update(
                summary=True,
                truncated=False,
                message_count=st.message_count,
                chunk_count=st.chunk_count,
                compression=comp,
                start_ns=start,
                end_ns=end,
                duration_s=span,
                schema_count=st.schema_count,
            )
        else:
            f.seek(0)
            sc = _scan(f)
            starts = [sc["first"][c] for c in sc["counts"]]
            ends = [sc["last"][c] for c in sc["counts"]]
            start = min(starts) if starts else None
            end = max(ends) if ends else None
            for cid, ch in sorted(sc["channels"].items()):
                topics.append(_topic_row(ch, sc["schemas"].get(ch.schema_id), sc["counts"].get(cid, 0),
                                         np.asarray(sc["times"].get(cid, []), dtype=np.int64)))
            metadata = sc["metadata"]
            out.update(
                summary=False,
                truncated=sc["truncated"],
                message_count=sum(sc["counts"].values()),
                chunk_count=None,
                compression=[],
                start_ns=start,
                end_ns=end,
                duration_s=(end - start) * 1e-9 if start is not None else 0.0,
                schema_count=len(sc["schemas"]),
            )
        out["topics"] = topics
        out["metadata"] = metadata
    return out


def _cut(text: str, full: bool) -> str:
    text = text.replace("\n", " ")
    return text if full or len(text) <= 120 else text[:117] + "..."


def render(d: dict[str, Any], full: bool = False) -> str:
    """Human-readable text of ``describe``'s result."""
    lines = [f"file:      {d['file']} ({d['size_bytes'] / 1e6:.2f} MB)"]
    lines.append(f"profile:   {d['profile'] or '(none)'}    library: {d['library'] or '-'}")
    if not d["summary"]:
        state = "cut off mid-record" if d["truncated"] else "records complete"
        lines.append(f"summary:   none - an unfinished file ({state}); counted by scanning")
    else:
        lines.append(f"chunks:    {d['chunk_count']} ({', '.join(d['compression']) or 'none'})")
    lines.append(f"start:     {_time_text(d['start_ns'])}")
    lines.append(f"end:       {_time_text(d['end_ns'])}")
    lines.append(f"duration:  {d['duration_s']:.3f} s    messages: {d['message_count']}")
    lines.append("topics:")
    w_topic = max([len(t["topic"]) for t in d["topics"]] + [5])
    w_schema = max([len(t["schema"]) for t in d["topics"]] + [6])
    lines.append(f"  {'topic':{w_topic}s}  {'schema':{w_schema}s}  {'encoding':14s} {'count':>9s} {'rate':>10s}")
    for t in d["topics"]:
        rate = "-" if t["rate_hz"] is None else f"{t['rate_hz']:.2f} Hz"
        enc = f"{t['message_encoding']}/{t['schema_encoding']}"
        lines.append(f"  {t['topic']:{w_topic}s}  {t['schema']:{w_schema}s}  {enc:14s} {t['count']:9d} {rate:>10s}")
    if d["metadata"]:
        lines.append("metadata:")
        for name, kv in d["metadata"].items():
            lines.append(f"  [{name}]")
            for k in sorted(kv):
                lines.append(f"    {k} = {_cut(kv[k], full)}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    d = describe(args.file)
    if args.json:
        json.dump(d, sys.stdout, indent=2, sort_keys=True)
        sys.stdout.write("\n")
    elif "topics" not in d:
        print(render_table(d))
    else:
        print(render(d, full=args.full))
    return 0
