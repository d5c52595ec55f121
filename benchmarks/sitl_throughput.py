"""SITL bridge throughput: samples/s of the ArduPilot JSON and PX4 simulator bridges.

For each bridge: (1) the per-chunk encoding alone (vectorised maths + one text/MAVLink
encoding per sample), (2) full lockstep round trips over 127.0.0.1 against a minimal peer
thread (ArduPilot: servo packet -> JSON reply; PX4: HIL_SENSOR -> HIL_ACTUATOR_CONTROLS).
Round trips are bounded by the loopback latency and the GIL shared with the peer thread, so
they are a lower bound of what a real autopilot process sees. Prints peak memory (ru_maxrss).

    python benchmarks/sitl_throughput.py [--seconds 20] [--rate 400]
"""

from __future__ import annotations

import argparse
import resource
import socket
import struct
import threading
import time

import numpy as np
from agisim_replay.adapters.sinks.sitl_ardupilot import ArdupilotJsonBridge, home_e7
from agisim_replay.adapters.sinks.sitl_px4 import Px4SimulatorBridge

from agisim_replay.pipeline import simulate
from agisim_replay.records import GimbalGeometry, RunInfo


def info(chunk) -> RunInfo:  # noqa: ANN001
    return RunInfo(chunk.t0_ns, 0.0, GimbalGeometry(), {}, 0, {"name": "bench"}, np.zeros(3),
                   np.zeros(3), "bench")


def bench_ardupilot(chunk) -> tuple[float, float]:  # noqa: ANN001
    n = len(chunk)
    bridge = ArdupilotJsonBridge("sitl+ardupilot://127.0.0.1:0?connect_timeout_s=10",
                                 {"quiet": True})
    bridge.open(info(chunk))
    bridge._home = home_e7(float(np.degrees(chunk.imu.lat_rad[0])), float(np.degrees(chunk.imu.lon_rad[0])),
                           float(chunk.imu.h_m[0]))
    t = time.perf_counter()
    bridge._bodies(chunk)
    encode = n / (time.perf_counter() - t)

    addr = bridge.address
    done = threading.Event()

    def peer() -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(2.0)
        fc = 0
        try:
            while fc < n:
                s.sendto(struct.pack("<HHI16H", 18458, 400, fc, *([1500] * 16)), addr)
                try:
                    s.recvfrom(4096)
                except TimeoutError:
                    break
                fc += 1
        finally:
            s.close()
            done.set()

    th = threading.Thread(target=peer, daemon=True)
    t = time.perf_counter()
    th.start()
    bridge.write(chunk)
    loop = n / (time.perf_counter() - t)
    th.join(5)
    bridge.close("ok")
    return encode, loop


def bench_px4(chunk) -> tuple[float, float]:  # noqa: ANN001
    from pymavlink.dialects.v20 import common as m2

    n = len(chunk)
    bridge = Px4SimulatorBridge("sitl+px4://127.0.0.1:0?mag=dipole&connect_timeout_s=10",
                                {"quiet": True})
    bridge.open(info(chunk))
    t = time.perf_counter()
    rows = bridge._rows(chunk)
    for k in range(n):
        bridge._pack(rows, k, 1000 * (k + 1), 0)
    encode = n / (time.perf_counter() - t)
    bridge.close("ok")

    bridge = Px4SimulatorBridge("sitl+px4://127.0.0.1:0?mag=dipole&connect_timeout_s=10",
                                {"quiet": True})
    bridge.open(info(chunk))
    addr = bridge.address

    def peer() -> None:
        mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
        s = socket.create_connection(addr, timeout=5.0)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        got = 0
        try:
            while got < n:
                data = s.recv(65536)
                if not data:
                    break
                for msg in mav.parse_buffer(data) or []:
                    if msg.get_type() == "HIL_SENSOR":
                        got += 1
                        s.sendall(m2.MAVLink_hil_actuator_controls_message(
                            msg.time_usec, [0.0] * 16, 1, 1).pack(mav))
        finally:
            s.close()

    th = threading.Thread(target=peer, daemon=True)
    th.start()
    t = time.perf_counter()
    bridge.write(chunk)
    loop = n / (time.perf_counter() - t)
    th.join(5)
    bridge.close("ok")
    return encode, loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds")
    ap.add_argument("--rate", type=float, default=400.0, help="IMU rate, Hz")
    args = ap.parse_args()
    chunk = simulate("synthetic:turn", imu_rate_hz=args.rate, duration_s=args.seconds, quiet=True)
    n = len(chunk)
    print(f"{n} samples ({args.seconds:g} s at {args.rate:g} Hz, synthetic:turn)")
    enc, loop = bench_ardupilot(chunk)
    print(f"ardupilot JSON: encode {enc:,.0f} samples/s; lockstep round trips {loop:,.0f} "
          f"samples/s ({loop / args.rate:.1f}x real time)")
    enc, loop = bench_px4(chunk)
    print(f"px4 MAVLink:    encode {enc:,.0f} samples/s; lockstep round trips {loop:,.0f} "
          f"samples/s ({loop / args.rate:.1f}x real time)")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory {peak:.0f} MiB")


if __name__ == "__main__":
    main()
