"""``motor_signal()`` of the log sources: the motors of the shared logs, on the log's clock,
normalised as the autopilot drives them (issue 19: the vibration model's lines and envelope)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]
LOGS = ROOT / ".." / "shared" / "logs"

pytestmark = [pytest.mark.shared_logs,
              pytest.mark.skipif(not LOGS.is_dir(), reason=f"shared logs not found at {LOGS}")]

#: log -> (kind, source, motors, range of the air median): ArduCopter's RCOU with SERVOn_FUNCTION
#: 33..36 (3.6) or the "Frame: QUAD" message (3.4, no SERVOn_FUNCTION), normalised by RC3_MIN/MAX
#: as ArduCopter does with MOT_PWM_MIN/MAX = 0; PX4's esc_status RPM (SITL: 6 slots, 4 driven);
#: a quadplane's four lift motors (servo5..8; servo11, a motor function never driven, left out;
#: Q_M_PWM_MIN/MAX = 0: the RC3 range)
EXPECT = {
    "copter_real_ap344_crash.bin": ("throttle", "RCOU C1, C2, C3, C4 (PWM 1130..1857 µs)", 4, (0.45, 0.65)),
    "copter_real_ap36dev_hover.bin": ("throttle", "RCOU C1, C2, C3, C4 (PWM 1017..1963 µs)", 4, (0.45, 0.65)),
    "quadplane_sitl_ap310.tlog": ("throttle", "SERVO_OUTPUT_RAW servo5, servo6, servo7, servo8 (PWM 1100..1900 µs)",
                                  4, None),
    "px4_sitl_quad_takeoff.ulg": ("rev_s", "esc_status RPM esc[0], esc[1], esc[2], esc[3] (rev/s)", 4, None),
}


@pytest.mark.parametrize("name", list(EXPECT))
def test_motor_signal_of_the_shared_logs(name: str) -> None:
    from agisim_replay.plugins import make_source

    if not (LOGS / name).is_file():
        pytest.fail(f"{name} missing from {LOGS}")
    src = make_source(str(LOGS / name), {})
    try:
        m = src.motor_signal()
        nav_t = src.nav.att.t_s
    finally:
        src.close()
    kind, source, n, air = EXPECT[name]
    assert m is not None and m.kind == kind and m.source == source and m.outputs.shape[1] == n
    # on the log's own clock: it spans the navigation solution's
    assert abs(m.t_s[0] - nav_t[0]) < 1.0 and abs(m.t_s[-1] - nav_t[-1]) < 1.0
    if kind == "throttle":
        assert m.outputs.min() >= 0.0 and m.outputs.max() <= 1.0
    else:  # a quad's rotors at some 50 rev/s (3000 rpm) in the SITL take-off
        assert 30.0 < m.outputs.max() < 100.0
    if air is not None:  # a hovering quad's motors sit near mid throttle
        flying = m.outputs.mean(axis=1) > 0.2
        assert air[0] < float(np.median(m.outputs[flying])) < air[1]
    # the envelope's regressors exist everywhere on the clock
    z = m.features(np.linspace(m.t_s[0], m.t_s[-1], 50))
    assert z.shape == (50, 2) and np.all(np.isfinite(z)) and np.all(z >= 0)


def test_a_log_without_motors_has_no_motor_signal() -> None:
    from agisim_replay.plugins import make_source

    name = "px4_real_vtol_hop.ulg"  # old PX4: actuator_outputs only (which outputs are motors is unknown)
    if not (LOGS / name).is_file():
        pytest.fail(f"{name} missing from {LOGS}")
    src = make_source(str(LOGS / name), {})
    try:
        assert src.motor_signal() is None
    finally:
        src.close()
    assert make_source("synthetic:static", {}).__class__.__name__ == "SyntheticSource"
