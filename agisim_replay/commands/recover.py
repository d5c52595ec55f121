"""Rebuild a valid, indexed MCAP file from what a killed run left behind (``*.mcap.partial``).

``agisim-replay recover FILE.mcap.partial [--out FILE.mcap]`` reads the file record by record
from its start (mcap's ``StreamReader``, chunk CRCs checked), keeps the header, schemas,
channels, metadata and every complete chunk, and stops at the first record that is cut off or
damaged (the end of a write the kill interrupted). It writes the kept records to a new file
with mcap's reference writer (chunks, message and chunk indexes, statistics, summary), adds a
metadata record ``agisim-replay.recover`` (input file name, messages and chunks kept, bytes
dropped) and says how many messages it kept. The output (default: the input without
``.partial``) is written as ``OUT.recovering`` and renamed when complete; an existing output is
replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass, field
from typing import Any

from ..errors import InputError, SinkError

EXAMPLE = "agisim-replay recover sim.mcap.partial --out sim.mcap"
MAGIC = b"\x89MCAP0\r\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.mcap.partial", help="MCAP file of a killed or unfinished run")
    parser.add_argument("--out", "-o", metavar="FILE.mcap", help="output (default: FILE without .partial)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output")
    parser.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")


@dataclass
class Recovered:
    """What :func:`recover` kept: messages (in all, per topic) and chunks, bytes dropped."""

    messages: int = 0
    chunks: int = 0
    dropped_bytes: int = 0
    complete: bool = False  # the input's data section was whole (it ended in DataEnd)
    orphans: int = 0  # messages whose channel record was never seen (not kept)
    per_topic: dict[str, int] = field(default_factory=dict)


def default_output(path: str) -> str:
    """``x.mcap.partial`` -> ``x.mcap``; anything else -> ``<stem>.recovered.mcap``."""
    if path.endswith(".partial"):
        return path[: -len(".partial")]
    stem = path[:-5] if path.endswith(".mcap") else path
    return stem + ".recovered.mcap"


def recover(src: str, dst: str) -> Recovered:
    """Copy every complete record of ``src`` into a new indexed MCAP ``dst`` (see the module
    docstring), streaming (memory does not grow with the file). ``dst`` is written in place;
    the caller handles temporary names."""
    from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap.writer import Writer

    out = Recovered()
    size = os.path.getsize(src)
    with open(src, "rb") as fh, open(dst, "wb") as fo:
        head = fh.read(len(MAGIC))
        if len(head) < len(MAGIC):
            raise InputError(f"{src} is shorter than the MCAP magic ({size} bytes): nothing to recover")
        if head != MAGIC:
            raise InputError(f"{src} is not an MCAP file (bad magic)")
        fh.seek(0)
        w: Writer | None = None
        schema_ids: dict[int, int] = {0: 0}
        channels: dict[int, tuple[int, str]] = {}

        def keep(rec: Any) -> None:
            assert w is not None
            if isinstance(rec, Schema):
                if rec.id not in schema_ids:
                    schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channels and rec.schema_id in schema_ids:
                    cid = w.register_channel(rec.topic, rec.message_encoding, schema_ids[rec.schema_id],
                                             dict(rec.metadata))
                    channels[rec.id] = (cid, rec.topic)
            elif isinstance(rec, Message):
                if rec.channel_id not in channels:
                    out.orphans += 1
                    return
                cid, topic = channels[rec.channel_id]
                w.add_message(cid, log_time=rec.log_time, data=rec.data, publish_time=rec.publish_time,
                              sequence=rec.sequence)
                out.messages += 1
                out.per_topic[topic] = out.per_topic.get(topic, 0) + 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.log_time, rec.create_time, rec.name, rec.media_type, rec.data)

        good_end = len(MAGIC)
        try:
            for rec in StreamReader(fh, validate_crcs=True, emit_chunks=True).records:
                if isinstance(rec, Header):
                    w = Writer(fo)  # zstd chunks of 1 MiB, every index
                    w.start(profile=rec.profile, library=rec.library)
                elif w is None:
                    break  # records before a header: not an MCAP data section
                elif isinstance(rec, Chunk):
                    inner = breakup_chunk(rec, validate_crc=True)  # the whole chunk, or an error
                    for r in inner:
                        keep(r)
                    out.chunks += 1
                elif isinstance(rec, DataEnd | Footer):
                    out.complete = True
                    break
                else:
                    keep(rec)
                good_end = fh.tell()
        except Exception:  # noqa: BLE001 - the cut-off or damaged end of a killed write
            pass
        if w is None:
            raise InputError(f"{src} has no complete MCAP header: nothing to recover")
        out.dropped_bytes = 0 if out.complete else max(0, size - good_end)
        w.add_metadata("agisim-replay.recover", {
            "from": os.path.basename(src),
            "messages": str(out.messages),
            "chunks": str(out.chunks),
            "dropped_bytes": str(out.dropped_bytes),
            "input_complete": "true" if out.complete else "false",
        })
        w.finish()
    return out


def run(args: argparse.Namespace) -> int:
    src = args.file
    dst = args.out or default_output(src)
    if not os.path.isfile(src):
        raise InputError(f"cannot read {src}: no such file")
    if os.path.abspath(dst) == os.path.abspath(src):
        raise InputError(f"the output {dst} is the input; name another with --out")
    if os.path.lexists(dst) and not args.overwrite:
        raise SinkError(f"{dst} already exists (use --overwrite to replace it)")
    tmp = dst + ".recovering"
    try:
        got = recover(src, tmp)
        os.replace(tmp, dst)
    except OSError as err:
        raise SinkError(f"cannot write {dst}: {err.strerror or err}") from err
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    if not args.quiet:
        tail = ("the input was complete" if got.complete else
                f"dropped the incomplete last {got.dropped_bytes} bytes")
        what = f"{got.messages} messages in {got.chunks} complete chunks" if got.chunks else "no complete chunk"
        print(f"agisim-replay: recovered {dst}: kept {what} of {src} ({tail})")
    return 0
