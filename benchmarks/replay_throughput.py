"""Log replay throughput: messages/s read per format, IMU samples/s of a 400 Hz replay.

    /work/venv/bin/python benchmarks/replay_throughput.py [--logs DIR] [--hour]

* read: every log in DIR (default ../shared/logs beside the repo) is opened by its source
  (parse + arrays + alignment) and its message count divided by the time taken;
* replay: the longest log (by navigation span) replayed at 400 Hz to ``null:`` and to CSV;
* ``--hour``: a synthetic one-hour DataFlash log (ATT/NKF1/POS 10 Hz, IMU 25 Hz) replayed to
  CSV at the default 200 Hz; the issue asks for under a minute.

Prints samples/s and the peak resident memory (``ru_maxrss``).
"""

from __future__ import annotations

import argparse
import resource
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def count_messages(path: Path, src: object) -> int:
    if path.suffix == ".bin":
        return int(sum(src.df.counts.values()))  # type: ignore[attr-defined]
    if path.suffix == ".tlog":
        return int(src.tl.n_messages)  # type: ignore[attr-defined]
    from pyulog import ULog

    return int(sum(len(d.data["timestamp"]) for d in ULog(str(path)).data_list))


def bench_read(logs: list[Path]) -> None:
    from agisim_replay.plugins import make_source

    print("read (source construction: parse, arrays, alignment inputs; a .bin is indexed by")
    print("      DFReader's C indexer and only the message types used are decoded)")
    make_source(str(logs[0]), {}).close()  # warm-up: module imports outside the timings
    for path in logs:
        t = time.perf_counter()
        src = make_source(str(path), {})
        dt = time.perf_counter() - t
        n = count_messages(path, src)
        span = float(src.nav.att.t_s[-1] - src.nav.att.t_s[0])  # type: ignore[attr-defined]
        src.close()
        print(f"  {path.name:34s} {n:8d} msgs {dt:7.3f} s  {n / dt:10.0f} msgs/s  ({span:6.1f} s of flight)")


def timed_run(cfg: Any) -> tuple[int, float]:
    """(samples, wall seconds) of one pipeline run."""
    from agisim_replay.pipeline import run

    t = time.perf_counter()
    summary = run(cfg)
    return int(summary.get("samples", 0)), time.perf_counter() - t


def bench_replay(path: Path, rate: float) -> None:
    from agisim_replay.pipeline import RunConfig

    for out in ("null:", "csv"):
        with tempfile.TemporaryDirectory() as tmp:
            target = "null:" if out == "null:" else str(Path(tmp) / "sim.csv")
            n, dt = timed_run(RunConfig(source=str(path), outputs=[target], imu_rate_hz=rate, quiet=True))
            print(f"  replay {path.name} at {rate:g} Hz -> {out:5s}: {n} samples in {dt:.2f} s = "
                  f"{n / dt:,.0f} samples/s, peak RSS {peak_mb():.0f} MB")


def synthetic_hour(path: Path, hours: float = 1.0) -> Path:
    """A DataFlash log of a vehicle circling for ``hours`` (vectorised writer)."""
    fmts = {
        "ATT": (65, "QccccCCCC", "<QhhhhHHHH", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw"),
        "NKF1": (66, "QccCfffffffccc", "<QhhHfffffffhhh", "TimeUS,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ"),
        "POS": (68, "QLLfff", "<Qiifff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt"),
        "IMU": (69, "QffffffIIfBB", "<QffffffIIfBB", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp,GyHlt,AcHlt"),
    }
    head = b""
    for name, (mid, fmt, st, cols) in fmts.items():
        head += b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", mid, 3 + struct.calcsize(st), name.encode(),
                                               fmt.encode(), cols.encode())
    dur = 3600.0 * hours
    w = 2 * np.pi / 120.0  # a 120 s circle at 20 m/s
    blocks = []
    for name, rate in (("ATT", 10.0), ("NKF1", 10.0), ("POS", 10.0), ("IMU", 25.0)):
        mid, _, st, cols = fmts[name]
        t = np.arange(0.0, dur, 1.0 / rate) + 10.0
        n = len(t)
        names = cols.split(",")
        dt = np.dtype([("h", "S3")] + [(c, st[1 + i]) for i, c in enumerate(names)]).newbyteorder("<")
        rec = np.zeros(n, dt)
        rec["h"] = b"\xa3\x95" + bytes([mid])
        rec["TimeUS"] = np.round(t * 1e6)
        yaw = np.degrees(w * t) % 360.0
        if name in ("ATT", "NKF1"):
            rec["Roll"] = np.round(100 * 25.0)
            rec["Yaw"] = np.round(100 * yaw)
        if name == "NKF1":
            rec["VN"] = 20.0 * np.cos(w * t)
            rec["VE"] = 20.0 * np.sin(w * t)
        if name == "POS":
            r = 20.0 / w
            rec["Lat"] = np.round((47.0 + np.degrees(r * np.sin(w * t) / 6.371e6)) * 1e7)
            rec["Lng"] = np.round((8.0 + np.degrees(-r * np.cos(w * t) / 6.371e6 / np.cos(np.radians(47)))) * 1e7)
            rec["Alt"] = 500.0
        if name == "IMU":
            rec["AccZ"] = -9.81
        blocks.append((t, rec.tobytes(), dt.itemsize))
    # interleave in one-second blocks so the file looks like a real log
    out = [head]
    for sec in range(int(dur)):
        for t, raw, size in blocks:
            a, b = np.searchsorted(t, [10.0 + sec, 11.0 + sec])
            out.append(raw[a * size:b * size])
    path.write_bytes(b"".join(out))
    return path


def bench_hour() -> None:
    from agisim_replay.pipeline import RunConfig

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        log = synthetic_hour(Path(tmp) / "hour.bin")
        print(f"  wrote a one-hour .bin ({log.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t:.1f} s")
        n, dt = timed_run(RunConfig(source=str(log), outputs=[str(Path(tmp) / "hour.csv")], quiet=True))
        print(f"  one-hour log -> CSV at 200 Hz: {n} samples in {dt:.1f} s = {n / dt:,.0f} samples/s, "
              f"peak RSS {peak_mb():.0f} MB ({'under' if dt < 60 else 'OVER'} a minute)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default=str(ROOT / ".." / "shared" / "logs"))
    ap.add_argument("--rate", type=float, default=400.0)
    ap.add_argument("--hour", action="store_true", help="also replay a synthetic one-hour log to CSV")
    args = ap.parse_args()
    import logging

    logging.getLogger("agisim_replay").setLevel(logging.ERROR)
    logs = sorted(p for p in Path(args.logs).glob("*") if p.suffix in (".bin", ".tlog", ".ulg"))
    import pymavlink.DFReader  # noqa: F401  (imports outside the timings)
    import pymavlink.mavutil  # noqa: F401
    import pyulog  # noqa: F401
    if logs:
        bench_read(logs)
        from agisim_replay.plugins import make_source

        spans = {}
        for p in logs:
            s = make_source(str(p), {})
            spans[p] = float(s.nav.att.t_s[-1] - s.nav.att.t_s[0])  # type: ignore[attr-defined]
            s.close()
        longest = max(spans, key=spans.__getitem__)
        print(f"replay (longest shared log: {longest.name}, {spans[longest]:.0f} s)")
        bench_replay(longest, args.rate)
    else:
        print(f"no logs in {args.logs}; skipping the read and replay benchmarks", file=sys.stderr)
    if args.hour:
        print("one-hour log")
        bench_hour()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
