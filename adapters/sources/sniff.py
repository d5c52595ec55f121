"""Tell a log's format from its first bytes, not from its file name.

What each format looks like at its start (from the formats' own readers and writers):

* PX4 ULog: the 7-byte magic ``'ULog' 01 12 35``, a version byte and a µs time stamp, then
  messages ``[uint16 size][uint8 type][size bytes]`` of the types pyulog knows (B F I M P Q A
  R D L C S O).
* ArduPilot DataFlash: messages ``a3 95 [id]``; a log begins with the FMT record that
  describes FMT itself (``a3 95 80``), then the FMT records of every other message.
* MAVLink telemetry log (.tlog): records ``[8-byte big-endian µs time][MAVLink packet]``,
  a packet being v1 (``fe len seq sys comp id payload crc2``) or v2 (``fd len incompat
  compat seq sys comp id3 payload crc2 [13-byte signature]``). A tlog of either version is
  told by several consecutive whole records whose time stamps stay within 3 days of each
  other (pymavlink's own resynchronisation criterion).

A file that is the rest of one of these with its start cut off (the ULog header and formats
lost, a DataFlash log without its FMT records, a tlog starting mid-packet) is told apart
from a file of another kind (:attr:`Sniffed.start_missing`). :func:`expect` turns a
disagreement between what a source needs and what the file holds into one error line.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from agisim_replay.errors import InputError

#: Bytes read from the start of a file to tell its format.
HEAD_BYTES = 1 << 16
ULOG_MAGIC = b"ULog\x01\x12\x35"
ULOG_HEADER_BYTES = 16  #: magic, version, uint64 µs time stamp
ULOG_TYPES = frozenset(b"BFIMPQARDLCSO")  #: message types of the ULog format (pyulog's MSG_TYPE_*)
DF_HEAD = b"\xa3\x95"
DF_FMT_ID = 0x80  #: DataFlash message id of FMT
TLOG_MAX_STEP_US = 3 * 24 * 3600 * 10**6  #: pymavlink's "reasonable" time stamp step (3 days)
TLOG_RECORDS = 4  #: consecutive whole records that make a tlog
ULOG_MESSAGES = 8  #: consecutive ULog messages that make the rest of a ULog
MAX_TLOG_RECORD = 8 + 12 + 255 + 13  #: time stamp + v2 header/crc + payload + signature
#: a file with at least one DataFlash message head per this many bytes is DataFlash data
DF_DENSITY_BYTES = 512


@dataclass(frozen=True)
class Format:
    """A log format: its name with an article, its file suffix and how its start looks."""

    key: str
    name: str
    suffix: str
    begins: str


FORMATS: dict[str, Format] = {
    "ulog": Format("ulog", "a PX4 ULog", ".ulg", "the magic 'ULog' 01 12 35 and then its message formats"),
    "dataflash": Format("dataflash", "an ArduPilot DataFlash log", ".bin", "its FMT records (a3 95 80)"),
    "tlog": Format("tlog", "a MAVLink telemetry log", ".tlog",
                   "a record of an 8-byte big-endian time stamp (microseconds) and a MAVLink v1 (fe) or v2 "
                   "(fd) packet"),
    "mavlink": Format("mavlink", "a raw MAVLink stream (packets without the tlog's time stamps)", "",
                      "a MAVLink v1 (fe) or v2 (fd) packet"),
    "csv": Format("csv", "a CSV truth file", ".csv", "a header row of column names"),
}
#: file suffix of a source -> the format its content must have
SUFFIX_KIND = {".ulg": "ulog", ".bin": "dataflash", ".tlog": "tlog", ".csv": "csv"}


@dataclass(frozen=True)
class Sniffed:
    """What the first bytes of a file say.

    kind: a key of :data:`FORMATS`, or None when the content matches none; start_missing: the
    file is the rest of a ``kind`` file whose start (header, format records, first packet) is
    missing or damaged; offset: the first byte of whole data (a tlog's first whole record);
    detail: one phrase saying what was seen.
    """

    kind: str | None
    start_missing: bool = False
    offset: int = 0
    detail: str = ""


def _hex(head: bytes, n: int = 8) -> str:
    """The first ``n`` bytes in hex, with their text when they are printable ASCII."""
    part = head[:n]
    text = part.decode("ascii", "replace")
    shown = f"{text!r} = " if text.isprintable() and text.isascii() else ""
    return f"{shown}{part.hex(' ')}" if part else "(nothing)"


def _mavlink_chain(buf: bytes, o: int, stamped: bool, need: int) -> tuple[int, bool]:
    """(whole MAVLink records walked from ``o``, up to ``need``; True when the walk stopped at
    the end of ``buf`` rather than at a record that is not MAVLink)."""
    pre = 8 if stamped else 0
    n, last_t = 0, None
    while n < need:
        p = o + pre
        if p + 3 > len(buf):
            return n, True
        magic, length = buf[p], buf[p + 1]
        if magic == 0xFE:
            total = pre + 8 + length
        elif magic == 0xFD:
            incompat = buf[p + 2]
            if incompat & ~1:  # only MAVLINK_IFLAG_SIGNED is defined
                return n, False
            total = pre + 12 + length + (13 if incompat & 1 else 0)
        else:
            return n, False
        if stamped:
            (t_us,) = struct.unpack_from(">Q", buf, o)
            if last_t is not None and abs(t_us - last_t) > TLOG_MAX_STEP_US:
                return n, False
            last_t = t_us
        if o + total > len(buf):
            return n, True
        n += 1
        o += total
    return n, False


def _is_mavlink_at(buf: bytes, o: int, stamped: bool, whole_file: bool, min_at_end: int) -> bool:
    n, at_end = _mavlink_chain(buf, o, stamped, TLOG_RECORDS)
    return n >= TLOG_RECORDS or (at_end and whole_file and n >= min_at_end)


def _ulog_chain(buf: bytes, o: int, need: int) -> tuple[int, bool]:
    """(ULog messages walked from ``o``, up to ``need``; True when stopped by the end of ``buf``)."""
    n = 0
    while n < need:
        if o + 3 > len(buf):
            return n, True
        size, typ = struct.unpack_from("<HB", buf, o)
        if typ not in ULOG_TYPES or size == 0:
            return n, False
        if o + 3 + size > len(buf):
            return n, True
        n += 1
        o += 3 + size
    return n, False


def sniff_bytes(head: bytes, whole_file: bool = False) -> Sniffed:
    """Tell the format of a file from its first bytes ``head`` (``whole_file``: it is all of it)."""
    if head.startswith(ULOG_MAGIC):
        return Sniffed("ulog")
    if head[:3] == DF_HEAD + bytes([DF_FMT_ID]):
        return Sniffed("dataflash")
    n0, at_end0 = _mavlink_chain(head, 0, True, TLOG_RECORDS)
    if n0 >= TLOG_RECORDS or (at_end0 and whole_file and n0 >= 1):
        return Sniffed("tlog")
    if head[:2] == DF_HEAD and len(head) >= 3:
        return Sniffed("dataflash", True, 0,
                       f"{FORMATS['dataflash'].name} begins with {FORMATS['dataflash'].begins}; this one begins "
                       f"with message id {head[2]} (the formats of its messages are lost)")
    n_df = head.count(DF_HEAD)
    if n_df >= 8 and n_df * DF_DENSITY_BYTES >= len(head):
        k = head.find(DF_HEAD)
        return Sniffed("dataflash", True, k,
                       f"DataFlash messages (a3 95) from byte {k} on, but no FMT records (a3 95 80) at the "
                       "start (the formats of its messages are lost)")
    if _is_mavlink_at(head, 0, False, whole_file, 1):
        return Sniffed("mavlink", False, 0, "MAVLink packets without tlog time stamps")
    for o in range(1, min(len(head), 16 * MAX_TLOG_RECORD)):
        if _is_mavlink_at(head, o, True, whole_file, 2):
            if n0 >= 1:  # a whole first record, damaged bytes after it: pymavlink resynchronises
                return Sniffed("tlog")
            return Sniffed("tlog", True, o, f"no whole tlog record before byte {o}")
    for o in range(0, min(max(len(head) - 3, 0), 8192)):
        if head[o + 2] not in ULOG_TYPES:
            continue
        n, at_end = _ulog_chain(head, o, ULOG_MESSAGES)
        if n >= ULOG_MESSAGES or (at_end and whole_file and n >= 3):
            if o == ULOG_HEADER_BYTES:
                why = (f"its {ULOG_HEADER_BYTES}-byte header does not hold the ULog magic 'ULog' 01 12 35 "
                       f"(it holds {_hex(head, 7)}), though ULog messages follow")
            else:
                why = (f"no ULog header (magic 'ULog' 01 12 35) at the start, but ULog messages from byte {o} "
                       "on (the message formats they need are lost)")
            return Sniffed("ulog", True, o, why)
    return Sniffed(None, False, 0, f"it begins with {_hex(head)}")


def sniff_file(path: str) -> Sniffed:
    """:func:`sniff_bytes` of the first :data:`HEAD_BYTES` of ``path``."""
    with open(path, "rb") as fh:
        head = fh.read(HEAD_BYTES)
        whole = len(fh.read(1)) == 0
    return sniff_bytes(head, whole)


def expect(path: str, kind: str) -> Sniffed:
    """Check that ``path`` holds a ``kind`` file (a key of :data:`FORMATS`); return what was seen.

    Raises :class:`InputError` (one line) when the content is another known format ("this
    looks like a DataFlash log ... (rename it .bin)"), when the start of a ULog or DataFlash
    log is missing (it cannot be read without its header), and when the content matches no
    format (naming what was expected). A tlog whose start is missing is returned with
    ``start_missing`` and the offset of its first whole record: the rest can be read. For
    ``kind="csv"`` only a known binary log is an error. An unreadable or empty file is
    returned as ``kind=None`` for the source to report.
    """
    want = FORMATS[kind]
    try:
        got = sniff_file(path)
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError:
        return Sniffed(None)
    if not head:
        return got
    if got.kind == kind:
        if got.start_missing and kind != "tlog":
            damaged = "damaged" if "header does not hold" in got.detail else "missing"
            raise InputError(f"{path}: the start of the file is {damaged}: {got.detail}")
        return got
    if got.kind is not None:
        other = FORMATS[got.kind]
        cut = " whose start is missing" if got.start_missing else ""
        fix = f" (rename it {other.suffix})" if other.suffix else " (agisim-replay reads .tlog files)"
        raise InputError(f"{path}: this looks like {other.name}{cut}, not {want.name}{fix}")
    if kind == "csv":
        return got
    raise InputError(f"{path}: not {want.name} ({got.detail}; {want.name} begins with {want.begins})")
