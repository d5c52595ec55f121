"""Per-topic digests of an MCAP file from two independent reader stacks.

``js_digest`` runs ``tests/js/decode_mcap.mjs`` (Node, with the TypeScript libraries Foxglove and
Lichtblick use: @mcap/core, @mcap/support, @foxglove/rosmsg, @foxglove/rosmsg2-serialization,
protobufjs); ``python_digest`` reads the same file with the ``mcap`` reader and decodes with
mcap_ros2 (cdr), google.protobuf (protobuf) and ``json``. Both return, per topic: count, decode
errors, the sum of log times, and per field path (``a.b[]`` for array elements) the number of
numeric values, the sum of their float64 bit patterns mod 2**64 (exact and independent of the
order of summation) and the distinct strings. Equal digests mean both stacks decoded every
message to the same numbers, bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import struct
import subprocess
from pathlib import Path
from typing import Any

JS_DIR = Path(__file__).resolve().parents[1] / "js"
_MASK = (1 << 64) - 1


def node_unavailable() -> str | None:
    """Why the Node readers cannot run here (None when they can)."""
    if shutil.which("node") is None:
        return "node is not on PATH (install Node >= 18; CI has it)"
    if not (JS_DIR / "node_modules" / "@mcap" / "core").is_dir():
        return f"the JS readers are not installed (run: npm ci --prefix {JS_DIR})"
    return None


def js_digest(paths: list[Path], stream: bool = False) -> dict[str, Any]:
    """{str(path): digest} from the Node readers (every path in one Node process); ``stream``:
    per-topic counts from @mcap/core's McapStreamReader instead (no index needed)."""
    out = subprocess.run(
        ["node", str(JS_DIR / "decode_mcap.mjs"), *(["--stream"] if stream else []), *map(str, paths)],
        capture_output=True, text=True, timeout=600, check=False,
    )
    if out.returncode != 0:
        raise RuntimeError(f"node failed ({out.returncode}): {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout)  # type: ignore[no-any-return]


# ------------------------------------------------------------------------------- python side
class _Acc:
    def __init__(self) -> None:
        self.fields: dict[str, list[Any]] = {}  # path -> [n, bits, sum]
        self.strings: dict[str, set[str]] = {}

    def number(self, path: str, x: float) -> None:
        f = self.fields.setdefault(path, [0, 0, 0.0])
        x = float(x)
        if math.isnan(x):
            x = math.nan
        f[0] += 1
        f[1] = (f[1] + struct.unpack("<Q", struct.pack("<d", x))[0]) & _MASK
        f[2] += x

    def walk(self, v: Any, path: str) -> None:
        from google.protobuf.message import Message

        if v is None:
            return
        if isinstance(v, bool):
            self.number(path, 1.0 if v else 0.0)
        elif isinstance(v, int | float):
            self.number(path, v)
        elif isinstance(v, str):
            self.strings.setdefault(path, set()).add(v)
        elif isinstance(v, bytes | bytearray | list | tuple):
            for x in v:
                self.walk(x, f"{path}[]")
        elif hasattr(v, "dtype") and hasattr(v, "tolist"):  # numpy arrays and scalars (rosbags)
            self.walk(v.tolist(), path)
        elif dataclasses.is_dataclass(v):  # rosbags message; ROS constants are UPPER_CASE, fields not
            for f in dataclasses.fields(v):
                if f.name != "__msgtype__" and not f.name.isupper():
                    self.walk(getattr(v, f.name), f"{path}.{f.name}" if path else f.name)
        elif isinstance(v, dict):
            for k, x in v.items():
                self.walk(x, f"{path}.{k}" if path else k)
        elif isinstance(v, Message):
            for fd in v.DESCRIPTOR.fields:
                is_msg = fd.message_type is not None
                repeated = fd.is_repeated if hasattr(fd, "is_repeated") else fd.label == fd.LABEL_REPEATED
                if is_msg and not repeated and not v.HasField(fd.name):
                    continue  # unset sub-message: protobufjs' toObject gives null
                val = getattr(v, fd.name)
                self.walk(list(val) if repeated else val, f"{path}.{fd.name}" if path else fd.name)
        elif hasattr(v, "__slots__"):  # mcap_ros2 dynamic message
            for k in v.__slots__:
                self.walk(getattr(v, k), f"{path}.{k}" if path else k)
        else:
            raise TypeError(f"unexpected {type(v).__name__} at {path}")


def _protobuf_decoder(schema: Any) -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # add each file after the files it imports
        added = [f for f in pending if all(d in {g.name for g in fds.file if g not in pending} for d in f.dependency)]
        if not added:
            raise ValueError(f"protobuf schema {schema.name}: unresolved imports")
        for f in added:
            pool.Add(f)
            pending.remove(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return cls.FromString


def python_digest(path: Path) -> dict[str, Any]:
    """The digest of ``path`` (same shape as the JS one) from the Python readers."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

    ros2 = Ros2DecoderFactory()
    topics: dict[str, Any] = {}
    accs: dict[str, _Acc] = {}
    decoders: dict[int, Any] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            topics[ch.topic] = {
                "schema": schema.name if schema else "", "schema_encoding": schema.encoding if schema else "",
                "message_encoding": ch.message_encoding, "count": 0, "errors": 0, "log_time_sum": 0,
            }
            accs[ch.topic] = _Acc()
            if ch.message_encoding == "cdr":
                decoders[cid] = ros2.decoder_for("cdr", schema)
            elif ch.message_encoding == "protobuf":
                decoders[cid] = _protobuf_decoder(schema)
            elif ch.message_encoding == "json":
                decoders[cid] = lambda data: json.loads(data.decode("utf-8"))
            else:
                raise ValueError(f"{ch.topic}: unsupported message encoding {ch.message_encoding}")
        for _schema, ch, msg in reader.iter_messages(log_time_order=True):
            t = topics[ch.topic]
            t["count"] += 1
            t["log_time_sum"] += msg.log_time
            accs[ch.topic].walk(decoders[ch.id](msg.data), "")
        metadata = [m.name for m in summary.metadata_indexes]
        stats = summary.statistics
    for topic, t in topics.items():
        acc = accs[topic]
        t["log_time_sum"] = str(t["log_time_sum"])
        t["fields"] = {p: {"n": n, "bits": format(b, "x"), "sum": s} for p, (n, b, s) in acc.fields.items()}
        t["strings"] = {p: sorted(s) for p, s in acc.strings.items()}
    return {
        "message_count": stats.message_count if stats else -1,
        "metadata": metadata,
        "topics": topics,
    }


def rosbags_digest(path: Path) -> dict[str, Any]:
    """Per-topic digest (counts, log times, fields) of any bag rosbags reads (rosbag1, rosbag2
    sqlite3/mcap), decoded with the message definitions the bag itself carries."""
    from rosbags.highlevel import AnyReader

    topics: dict[str, Any] = {}
    accs: dict[str, _Acc] = {}
    with AnyReader([Path(path)]) as reader:
        for conn in reader.connections:
            topics[conn.topic] = {"schema": conn.msgtype, "count": 0, "log_time_sum": 0}
            accs[conn.topic] = _Acc()
        for conn, t, raw in reader.messages():
            topics[conn.topic]["count"] += 1
            topics[conn.topic]["log_time_sum"] += t
            accs[conn.topic].walk(reader.deserialize(raw, conn.msgtype), "")
    for topic, t in topics.items():
        acc = accs[topic]
        t["log_time_sum"] = str(t["log_time_sum"])
        t["fields"] = {p: {"n": n, "bits": format(b, "x"), "sum": s} for p, (n, b, s) in acc.fields.items()}
        t["strings"] = {p: sorted(s) for p, s in acc.strings.items()}
    return {"topics": topics}


def compare(js: dict[str, Any], py: dict[str, Any]) -> list[str]:
    """Differences between a JS and a Python digest of one file (empty: they agree)."""
    problems: list[str] = []
    if "open_error" in js:
        return [f"the JS reader could not open the file: {js['open_error']}"]
    if js["message_count"] != py["message_count"]:
        problems.append(f"statistics message count {js['message_count']} != {py['message_count']}")
    if set(js["topics"]) != set(py["topics"]):
        problems.append(f"topics differ: {sorted(js['topics'])} != {sorted(py['topics'])}")
    for topic in sorted(set(js["topics"]) & set(py["topics"])):
        a, b = js["topics"][topic], py["topics"][topic]
        if a["errors"]:
            problems.append(f"{topic}: {a['errors']} of {a['count']} messages fail in JS: {a['first_error']}")
        for key in ("count", "log_time_sum", "schema", "message_encoding"):
            if a[key] != b[key]:
                problems.append(f"{topic}: {key} {a[key]!r} (JS) != {b[key]!r} (Python)")
        if set(a["fields"]) != set(b["fields"]):
            problems.append(f"{topic}: numeric fields differ: {sorted(set(a['fields']) ^ set(b['fields']))}")
        for p in sorted(set(a["fields"]) & set(b["fields"])):
            fa, fb = a["fields"][p], b["fields"][p]
            if fa["n"] != fb["n"] or fa["bits"] != fb["bits"]:
                problems.append(f"{topic}.{p}: JS n={fa['n']} sum={fa['sum']!r}, Python n={fb['n']} sum={fb['sum']!r}")
        if a["strings"] != b["strings"]:
            problems.append(f"{topic}: strings differ")
    return problems
