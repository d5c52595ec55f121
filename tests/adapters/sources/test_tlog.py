"""MAVLink .tlog source: units, scaling and time stamps from tlogs this test encodes with pymavlink.

A tlog record is an 8-byte big-endian µs Unix reception time followed by one MAVLink packet.
"""

from __future__ import annotations

import logging
import math
import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")
from agisim_replay.adapters.sources.tlog import TlogSource
from pymavlink.dialects.v10 import ardupilotmega as mav1
from pymavlink.dialects.v20 import ardupilotmega as mav2

from agisim_replay.core.rotation import dcm_to_euler, euler_to_dcm
from agisim_replay.errors import AgisimError, InputError, SourceError, UsageError

from helpers.logedit import tlog_records

WALL0_US = 1_700_000_000_000_000  # reception clock at boot (µs, Unix)
LAT0, LON0 = -35.3632621, 149.1652374


class Tlog:
    """Collects (reception µs, packet) records and writes them in reception order."""

    def __init__(self, sysid: int = 1, v2: bool = True) -> None:
        self.mav = (mav2 if v2 else mav1).MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mod = mav2 if v2 else mav1
        self.recs: list[tuple[int, int, bytes]] = []

    def add(self, rx_us: int, name: str, **fields: object) -> None:
        cls = getattr(self.mod, f"MAVLink_{name.lower()}_message")
        msg = cls(**fields)
        self.recs.append((int(rx_us), len(self.recs), msg.pack(self.mav)))

    def bytes(self) -> bytes:
        return b"".join(struct.pack(">Q", t) + b for t, _, b in sorted(self.recs))

    def write(self, path: Path) -> Path:
        path.write_bytes(self.bytes())
        return path


def gpi(t: Tlog, rx: int, boot_ms: int, lat=LAT0, lon=LON0, alt_m=584.0, v=(0.0, 0.0, 0.0)) -> None:
    t.add(rx, "GLOBAL_POSITION_INT", time_boot_ms=boot_ms, lat=int(round(lat * 1e7)), lon=int(round(lon * 1e7)),
          alt=int(round(alt_m * 1000)), relative_alt=0, vx=int(round(v[0] * 100)), vy=int(round(v[1] * 100)),
          vz=int(round(v[2] * 100)), hdg=0)


def att(t: Tlog, rx: int, boot_ms: int, rpy=(0.0, 0.0, 0.0)) -> None:
    t.add(rx, "ATTITUDE", time_boot_ms=boot_ms, roll=rpy[0], pitch=rpy[1], yaw=rpy[2], rollspeed=0.0,
          pitchspeed=0.0, yawspeed=0.0)


def basic_log(n: int = 40, rate_hz: float = 4.0, latency_us=None, sysid: int = 1, v2: bool = True) -> Tlog:
    t = Tlog(sysid, v2)
    rng = np.random.default_rng(0)
    t.add(WALL0_US, "HEARTBEAT", type=1, autopilot=3, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3)
    for k in range(n):
        boot_ms = 60_000 + int(round(k * 1000 / rate_hz))
        lat_us = int(rng.uniform(20_000, 200_000)) if latency_us is None else latency_us
        rx = WALL0_US + boot_ms * 1000 + lat_us
        gpi(t, rx, boot_ms, v=(1.0 + 0.01 * k, -0.5, 0.25), alt_m=584.0 + 0.1 * k)
        att(t, rx + 1000, boot_ms, rpy=(0.1, -0.2, 3.0))
    return t


# ---------------------------------------------------------------- tests
def test_units_and_scaling(tmp_path: Path) -> None:
    t = Tlog()
    t.add(WALL0_US, "HEARTBEAT", type=1, autopilot=3, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3)
    for k in range(20):
        boot_ms = 10_000 + 250 * k
        rx = WALL0_US + boot_ms * 1000 + 50_000
        gpi(t, rx, boot_ms, lat=LAT0 + 1e-5 * k, alt_m=584.07, v=(-1.88, 0.06, 0.31))
        att(t, rx, boot_ms, rpy=(-0.0247, 0.0025, 2.45))
        t.add(rx, "GPS_RAW_INT", time_usec=boot_ms * 1000, fix_type=3, lat=0, lon=0, alt=584070, eph=100, epv=100,
              vel=0, cog=0, satellites_visible=10, alt_ellipsoid=584070 + 19_350)  # MAVLink 2 extension
        t.add(rx, "RAW_IMU", time_usec=boot_ms * 1000 + 123, xacc=33, yacc=-10, zacc=-999, xgyro=-9, ygyro=3,
              zgyro=-231, xmag=0, ymag=0, zmag=0)
        t.add(rx, "SCALED_IMU2", time_boot_ms=boot_ms, xacc=1000, yacc=0, zacc=0, xgyro=1000, ygyro=0, zgyro=0,
              xmag=0, ymag=0, zmag=0)
        t.add(rx, "SCALED_IMU", time_boot_ms=boot_ms, xacc=0, yacc=-500, zacc=0, xgyro=0, ygyro=250, zgyro=0,
              xmag=0, ymag=0, zmag=0)
        t.add(rx, "HIGHRES_IMU", time_usec=boot_ms * 1000, xacc=0.5, yacc=0.0, zacc=-9.7, xgyro=0.01, ygyro=0.0,
              zgyro=-0.02, xmag=0, ymag=0, zmag=0, abs_pressure=0, diff_pressure=0, pressure_alt=0,
              temperature=0, fields_updated=0)
    path = t.write(tmp_path / "units.tlog")
    src = TlogSource(str(path), {})
    nav = src.nav
    np.testing.assert_allclose(np.degrees(nav.pos.values[:, 0]), LAT0 + 1e-5 * np.arange(20), atol=6e-8)  # 1e-7 deg
    np.testing.assert_allclose(np.degrees(nav.pos.values[:, 1]), LON0, atol=6e-8)
    # mm AMSL + the GPS_RAW_INT alt_ellipsoid - alt separation (19.35 m)
    np.testing.assert_allclose(nav.pos.values[:, 2], 584.07 + 19.35, atol=1e-6)
    np.testing.assert_allclose(nav.vel.values, np.tile([-1.88, 0.06, 0.31], (20, 1)), atol=1e-9)  # cm/s
    np.testing.assert_allclose(dcm_to_euler(nav.att.values), np.tile([-0.0247, 0.0025, 2.45], (20, 1)), atol=1e-6)
    # time_boot_ms spacing is kept exactly; t0 is the first reception time
    assert src.t0_ns == WALL0_US * 1000
    np.testing.assert_allclose(np.diff(nav.pos.t_s), 0.25, atol=1e-9)
    imus = {i.name: i for i in src.recorded_imus()}
    raw, sc2 = imus["RAW_IMU"], imus["SCALED_IMU2"]
    np.testing.assert_allclose(raw.accel[0], np.array([33, -10, -999]) * 9.80665e-3)  # mg
    np.testing.assert_allclose(raw.gyro[0], [-9e-3, 3e-3, -0.231])  # mrad/s
    np.testing.assert_allclose(sc2.accel[0], [9.80665, 0, 0])
    np.testing.assert_allclose(sc2.gyro[0], [1.0, 0, 0])
    np.testing.assert_allclose(imus["SCALED_IMU"].accel[0], [0, -0.5 * 9.80665, 0])
    np.testing.assert_allclose(imus["SCALED_IMU"].gyro[0], [0, 0.25, 0])
    hr = imus["HIGHRES_IMU"]  # already SI (m/s², rad/s)
    np.testing.assert_allclose(hr.accel[0], [0.5, 0.0, -9.7], rtol=1e-6)
    np.testing.assert_allclose(hr.gyro[0], [0.01, 0.0, -0.02], rtol=1e-6)
    assert raw.t_s[0] - nav.pos.t_s[0] == pytest.approx(123e-6, abs=1e-9)  # time_usec vs time_boot_ms
    assert any("alt_ellipsoid" in n for n in nav.notes)


def test_attitude_quaternion_is_preferred_and_trim_applied(tmp_path: Path) -> None:
    t = basic_log(20)
    q = [math.cos(0.25), 0.0, 0.0, math.sin(0.25)]  # yaw 0.5 rad
    for k in range(20):
        boot_ms = 60_000 + 250 * k
        t.add(WALL0_US + boot_ms * 1000 + 30_000, "ATTITUDE_QUATERNION", time_boot_ms=boot_ms, q1=q[0], q2=q[1],
              q3=q[2], q4=q[3], rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0)
    t.add(WALL0_US + 1000, "PARAM_VALUE", param_id=b"AHRS_TRIM_X", param_value=0.05, param_type=9, param_count=2,
          param_index=0)
    path = t.write(tmp_path / "q.tlog")
    src = TlogSource(str(path), {})
    expected = euler_to_dcm(np.array([0.0, 0.0, 0.5])) @ euler_to_dcm(np.array([0.05, 0.0, 0.0]))
    np.testing.assert_allclose(src.nav.att.values[0], expected, atol=1e-6)
    assert src.params["AHRS_TRIM_X"] == pytest.approx(0.05)


def test_reception_jitter_and_out_of_order_arrivals_do_not_reach_the_truth(tmp_path: Path) -> None:
    t = basic_log(60)
    # a stale burst: a copy of an old message arrives late through a second link
    gpi(t, WALL0_US + 75_000_000, 60_000 + 250 * 50, v=(1.5, -0.5, 0.25))
    path = t.write(tmp_path / "jitter.tlog")
    src = TlogSource(str(path), {})
    tp = src.nav.pos.t_s
    assert np.all(np.diff(tp) > 0)
    # boot-clock spacing despite 20-200 ms random latency
    np.testing.assert_allclose(np.diff(tp), 0.25, atol=1e-9)
    # shifted by the least delay seen: first sample at boot 60 s -> within 200 ms of reception
    assert 60.0 < tp[0] + 1e-9 < 60.2 + 1e-9


def test_simstate_truth_takes_the_burst_time(tmp_path: Path) -> None:
    t = basic_log(40, latency_us=150_000)
    for k in range(40):
        boot_ms = 60_000 + 250 * k
        # SIMSTATE has no time field: received 2 ms after the burst's ATTITUDE (itself 1 ms
        # after GLOBAL_POSITION_INT, same time_boot_ms)
        t.add(WALL0_US + boot_ms * 1000 + 150_000 + 3000, "SIMSTATE", roll=0.3, pitch=0.0, yaw=1.0, xacc=0.0,
              yacc=0.0, zacc=-9.8, xgyro=0.0, ygyro=0.0, zgyro=0.0, lat=int(LAT0 * 1e7), lng=int(LON0 * 1e7))
    # a stale burst (boot time 62.5 s) delivered 5 s late through a second link: its SIMSTATE
    # belongs at the burst's own time, next to its ATTITUDE, not at the reception time
    stale_rx = WALL0_US + 67_500_000 + 150_000 + 100_000  # between two regular bursts
    att(t, stale_rx, 62_500, rpy=(0.1, -0.2, 3.0))
    t.add(stale_rx + 2000, "SIMSTATE", roll=0.3, pitch=0.0, yaw=1.0, xacc=0.0, yacc=0.0, zacc=-9.8, xgyro=0.0,
          ygyro=0.0, zgyro=0.0, lat=int(LAT0 * 1e7), lng=int(LON0 * 1e7))
    path = t.write(tmp_path / "sim.tlog")
    src_sim = TlogSource(str(path), {"truth": "sim"})
    is_stale = src_sim.tl.msgs["SIMSTATE"]["_t_us"] == stale_rx + 2000
    stale_t = float(src_sim._rx_t("SIMSTATE", partner="ATTITUDE")[is_stale][0])
    assert stale_t - (62.5 + src_sim._ep_off[0]) == pytest.approx(0.002, abs=1e-6)
    nav = src_sim.nav
    base = TlogSource(str(path), {}).nav
    # the burst's boot time + the 2 ms elapsed since the ATTITUDE received just before it
    # (the stale copy lands on its original's instant and adds no new time)
    np.testing.assert_allclose(np.unique(np.round(nav.att.t_s, 6)), np.round(base.pos.t_s + 0.002, 6), atol=1e-6)
    np.testing.assert_allclose(dcm_to_euler(nav.att.values[0]), [0.3, 0.0, 1.0], atol=1e-6)
    assert any("SIMSTATE" in n for n in nav.notes)
    nosim = basic_log(10).write(tmp_path / "nosim.tlog")
    with pytest.raises(SourceError, match="SIMSTATE"):
        TlogSource(str(nosim), {"truth": "sim"})


def test_gimbal_messages_become_joint_angles(tmp_path: Path) -> None:
    t = basic_log(20)  # vehicle attitude roll 0.1, pitch -0.2, yaw 3.0
    for k in range(20):
        boot_ms = 60_000 + 250 * k
        rx = WALL0_US + boot_ms * 1000 + 10_000
        q = [math.cos(-0.25), 0.0, math.sin(-0.25), 0.0]  # pitch -0.5 rad, earth frame yaw 0
        t.add(rx, "GIMBAL_DEVICE_ATTITUDE_STATUS", target_system=0, target_component=0, time_boot_ms=boot_ms,
              flags=64, q=q, angular_velocity_x=0.0, angular_velocity_y=0.0, angular_velocity_z=0.0, failure_flags=0)
    path = t.write(tmp_path / "gimbal.tlog")
    src = TlogSource(str(path), {})
    C_bc_n = euler_to_dcm(np.array([0.1, -0.2, 3.0]))
    ang = src.nav.gimbal.values[0]
    C_bI_n = C_bc_n @ euler_to_dcm(ang[::-1])
    np.testing.assert_allclose(C_bI_n, euler_to_dcm(np.array([0.0, -0.5, 0.0])), atol=1e-6)
    # MOUNT_STATUS: roll/pitch horizon-relative, yaw relative to the nose (cdeg)
    t2 = basic_log(20)
    for k in range(20):
        t2.add(WALL0_US + (60_000 + 250 * k) * 1000 + 20_000, "MOUNT_STATUS", target_system=0, target_component=0,
               pointing_a=-3000, pointing_b=0, pointing_c=4500)
    src2 = TlogSource(str(t2.write(tmp_path / "mount.tlog")), {})
    C_bI_n = C_bc_n @ euler_to_dcm(src2.nav.gimbal.values[0][::-1])
    np.testing.assert_allclose(dcm_to_euler(C_bI_n), [0.0, math.radians(-30), 3.0 + math.radians(45) - 2 * math.pi],
                               atol=1e-6)


def test_reboot_and_gaps_split_segments(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    t = basic_log(40)
    # reboot 20 s after the last message: boot clock restarts at 5 s
    for k in range(40):
        boot_ms = 5_000 + 250 * k
        rx = WALL0_US + 90_000_000 + 250_000 * k + 40_000
        gpi(t, rx, boot_ms)
        att(t, rx, boot_ms)
    path = t.write(tmp_path / "reboot.tlog")
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        src = TlogSource(str(path), {})
        segs = list(src.segments())
    assert len(segs) == 2
    p0, p1 = next(iter(segs[0].pieces)), next(iter(segs[1].pieces))
    assert p1.t_start_s > p0.t_end_s + 10.0
    assert any("new segment" in r.message for r in caplog.records)
    with pytest.raises(InputError):
        list(TlogSource(str(path), {"strict": True}).segments())


def test_other_systems_are_ignored(tmp_path: Path) -> None:
    t = basic_log(30)
    other = basic_log(10, sysid=7)
    t.recs += [(r[0] + 5, r[1] + 10_000, r[2]) for r in other.recs]
    src = TlogSource(str(t.write(tmp_path / "two.tlog")), {})
    assert src.sysid == 1 and len(src.nav.pos) == 30


def test_mavlink1_logs_read(tmp_path: Path) -> None:
    src = TlogSource(str(basic_log(20, v2=False).write(tmp_path / "v1.tlog")), {})
    assert len(src.nav.att) == 20 and any("AMSL used as ellipsoidal" in n for n in src.nav.notes)


@pytest.mark.parametrize("content", [b"", bytes(np.random.default_rng(2).integers(0, 256, 30000, dtype=np.uint8)),
                                     b"\xa3\x95\x80" + bytes(86) * 30, b"%PDF-1.4 not a tlog\n" * 100])
def test_bad_files_give_one_clear_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.tlog"
    path.write_bytes(content)
    with pytest.raises((SourceError, InputError)) as err:
        TlogSource(str(path), {})
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_missing_position_or_attitude(tmp_path: Path) -> None:
    t = Tlog()
    for k in range(10):
        gpi(t, WALL0_US + k * 250_000, 1000 + 250 * k)
    with pytest.raises(SourceError, match="attitude"):
        TlogSource(str(t.write(tmp_path / "noatt.tlog")), {})
    t = Tlog()
    for k in range(10):
        att(t, WALL0_US + k * 250_000, 1000 + 250 * k)
    with pytest.raises(SourceError, match="position"):
        TlogSource(str(t.write(tmp_path / "nopos.tlog")), {})


def test_cut_log_replays_what_it_has(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    data = basic_log(80).bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 11])
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        src = TlogSource(str(cut), {})
    assert any("cut" in r.message for r in caplog.records)
    assert 30 <= len(src.nav.pos) <= 41
    assert len(list(src.segments())) == 1
    tiny = tmp_path / "tiny.tlog"
    tiny.write_bytes(data[:60])
    with pytest.raises(AgisimError) as err:
        TlogSource(str(tiny), {})
    assert "\n" not in str(err.value)


def test_option_values_are_validated(tmp_path: Path) -> None:
    path = basic_log(10).write(tmp_path / "o.tlog")
    with pytest.raises(UsageError):
        TlogSource(str(path), {"max_gap_s": 0})
    TlogSource(str(path), {"ekf_core": 1, "jsbsim_root": None})  # other sources' keys are ignored


def test_gimbal_source_profile_replays_the_mount_angles(tmp_path: Path) -> None:
    from agisim_replay.pipeline import simulate

    t = basic_log(40)
    for k in range(40):
        t.add(WALL0_US + (60_000 + 250 * k) * 1000 + 20_000, "MOUNT_STATUS", target_system=0, target_component=0,
              pointing_a=-3000, pointing_b=0, pointing_c=4500)
    src = TlogSource(str(t.write(tmp_path / "mount.tlog")), {})
    expected = src.nav.gimbal.values[0]
    ch = simulate(src, gimbal="source", imu="none", imu_rate_hz=20.0)
    # constant mount angles: the replayed joint angles are the ones the log carries
    np.testing.assert_allclose(ch.gimbal_rad, np.tile(expected, (len(ch), 1)), atol=1e-9)
    C_bI_n = euler_to_dcm(ch.imu.rpy_rad[len(ch) // 2])
    np.testing.assert_allclose(dcm_to_euler(C_bI_n)[:2], [0.0, math.radians(-30)], atol=1e-6)


# ---------------------------------------------------------------- damaged time stamps
SAMPLE = Path(__file__).resolve().parents[3] / "samples" / "c310_paper.tlog"
SHARED_TLOG = Path(__file__).resolve().parents[3] / ".." / "shared" / "logs" / "quadplane_sitl_ap310.tlog"


@pytest.mark.parametrize("path", [SAMPLE, pytest.param(SHARED_TLOG, marks=pytest.mark.skipif(
    not SHARED_TLOG.is_file(), reason=f"shared log {SHARED_TLOG} not found"))], ids=lambda p: p.name)
def test_flipped_time_stamp_bytes_keep_every_message(path: Path, tmp_path: Path,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    """Regression: a flipped top bit of a tlog time stamp (not covered by the MAVLink CRC) gave
    ``OverflowError: Python int too large to convert to C long`` in TlogFile."""
    data = path.read_bytes()
    recs = tlog_records(data)
    assert recs[-1][1] == len(data)
    gpi_at = [o for o, _, mid in recs if mid == 33]  # GLOBAL_POSITION_INT
    att_at = [o for o, _, mid in recs if mid == 30]  # ATTITUDE
    bad = bytearray(data)
    bad[gpi_at[len(gpi_at) // 2]] ^= 0x80  # + 2**63 µs: beyond int64
    bad[att_at[len(att_at) // 3] + 1] ^= 0x40  # + 2**54 µs (571 years)
    bad[att_at[2 * len(att_at) // 3] + 3] ^= 0x01  # +- 2**32 µs (72 min), up or down
    flipped = tmp_path / "flipped.tlog"
    flipped.write_bytes(bytes(bad))
    clean = TlogSource(str(path), {})
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        src = TlogSource(str(flipped), {})
    assert [r.message for r in caplog.records if "time stamp" in r.message] == [
        f"{flipped}: 3 reception time stamp(s) out of line with their neighbours (damaged bytes?) replaced by "
        "the previous message's"]
    # every message is kept, and the boot-stamped navigation streams are untouched
    assert src.tl.n_messages == clean.tl.n_messages == len(recs)
    for typ, tab in clean.tl.msgs.items():
        assert len(src.tl.msgs[typ]["_t_us"]) == len(tab["_t_us"]), typ
    assert src.t0_ns == clean.t0_ns
    for name in ("pos", "vel", "att"):
        a, b = getattr(src.nav, name), getattr(clean.nav, name)
        np.testing.assert_array_equal(a.t_s, b.t_s)
        np.testing.assert_array_equal(a.values, b.values)
    assert len(list(src.segments())) == len(list(clean.segments()))


def test_repair_stamps_keeps_real_clock_steps_and_gaps() -> None:
    from agisim_replay.adapters.sources.tlog import repair_stamps_us

    s = 1e6
    t = np.r_[np.arange(10) * 0.1, 60 + np.arange(5) * 0.1, 30 + np.arange(5) * 0.1, 100.0, 200.0, 200.1] * s
    t = np.round(t)
    out, ok, n = repair_stamps_us(t)  # a gap, a clock step back, lone sparse messages: all real
    assert n == 0 and ok.all() and np.array_equal(out, t.astype(np.int64))
    spiky = t.copy()
    spiky[4] = 2.0**64  # damaged: neither neighbour confirms it, out of order with both
    spiky[0] = 9e17  # the first message: the next confirmed one says it is out of order
    out, ok, n = repair_stamps_us(spiky)
    assert n == 2 and ok.all()
    assert out[4] == t[3] and out[0] == t[1]
