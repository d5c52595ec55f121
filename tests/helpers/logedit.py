"""Where the records and time fields of a log file are, to damage or shift them in tests.

* tlog: records ``[8-byte big-endian µs reception time][MAVLink v1/v2 packet]``;
* DataFlash: ``TimeUS`` (uint64 LE) right after the 3-byte head of every message whose first
  column it is (offsets from pymavlink's ``DFReader`` index);
* ULog: the uint64 ``timestamp`` that opens every data ('D', after the 2-byte msg_id) and
  logging ('L', after the level byte) message.

A time field is (byte offset, struct format); :func:`shift_times` adds a µs delta to some.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

TimeField = tuple[int, str]


def tlog_records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, end, message id) of each whole record at the start of a tlog (stops at the
    first record that is cut or not MAVLink)."""
    out, o = [], 0
    while o + 18 <= len(data):
        magic, length = data[o + 8], data[o + 9]
        if magic == 0xFE:
            end, mid = o + 16 + length, data[o + 13]
        elif magic == 0xFD:
            end = o + 20 + length + (13 if data[o + 10] & 1 else 0)
            mid = int.from_bytes(data[o + 15:o + 18], "little")
        else:
            break
        if end > len(data):
            break
        out.append((o, end, mid))
        o = end
    return out


def tlog_time_fields(data: bytes) -> list[TimeField]:
    return [(o, ">Q") for o, _, _ in tlog_records(data)]


def dataflash_index(path: Path) -> list[tuple[int, int, str, bool]]:
    """(offset, length, message name, TimeUS is its first field) of every whole message of a
    DataFlash log, in file order (from pymavlink's ``DFReader`` index)."""
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path), zero_time_base=False)
    size = path.stat().st_size
    out = []
    try:
        for mtype, offs in enumerate(r.offsets):
            fmt = r.formats.get(mtype)
            if fmt is None:
                continue
            timed = bool(fmt.columns) and fmt.columns[0] == "TimeUS" and fmt.msg_struct.lstrip("<")[:1] == "Q"
            out += [(int(o), fmt.len, fmt.name, timed) for o in offs if int(o) + fmt.len <= size]
    finally:
        r.data_map.close()
        r.filehandle.close()
    return sorted(out)


def dataflash_time_fields(path: Path, names: set[str] | None = None) -> list[TimeField]:
    """``TimeUS`` fields of a DataFlash log (of the messages ``names``, default all), in file order."""
    return [(o + 3, "<Q") for o, _, name, timed in dataflash_index(path)
            if timed and (names is None or name in names)]


def dataflash_time_us(data: bytes, offset: int) -> int:
    """``TimeUS`` of the message at ``offset``."""
    return int(struct.unpack_from("<Q", data, offset + 3)[0])


def dataflash_fmt_end(data: bytes) -> int:
    """End of the FMT block at the start of a DataFlash log (FMT records are 89 bytes)."""
    end = 0
    while data[end:end + 3] == b"\xa3\x95\x80":
        end += 89
    return end


def ulog_time_fields(data: bytes) -> tuple[list[TimeField], int]:
    """(time fields of the 'D' and 'L' messages, offset of the first 'D' message)."""
    o, out, first_data = 16, [], 0
    while o + 3 <= len(data):
        size, typ = struct.unpack_from("<HB", data, o)
        if o + 3 + size > len(data):
            break
        if typ == ord("D"):
            first_data = first_data or o
            out.append((o + 5, "<Q"))
        elif typ == ord("L"):
            out.append((o + 4, "<Q"))
        o += 3 + size
    return out, first_data or 16


def shift_times(data: bytes | bytearray, fields: list[TimeField], delta_us: int) -> bytearray:
    """``data`` with ``delta_us`` added (modulo 2**64) to each of ``fields``."""
    buf = bytearray(data)
    for at, kind in fields:
        (t,) = struct.unpack_from(kind, buf, at)
        struct.pack_into(kind, buf, at, (t + delta_us) % 2**64)
    return buf


def dataflash_select(data: bytes, index: list[tuple[int, int, str, bool]], keep: Callable[[str, int | None], bool]) -> bytes:
    """A DataFlash log of the FMT records and the messages that ``keep(name, TimeUS or None)``
    accepts (``index`` from :func:`dataflash_index`), in file order."""
    return b"".join(data[o:o + n] for o, n, name, timed in index
                    if name == "FMT" or keep(name, dataflash_time_us(data, o) if timed else None))
