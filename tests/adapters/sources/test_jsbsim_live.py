"""The live JSBSim source: specs, frames, streaming, consistency, bad input."""

from __future__ import annotations

import logging
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

jsbsim = pytest.importorskip("jsbsim")

from agisim_replay.adapters.sources.jsbsim_live import FT, JsbsimSource  # noqa: E402

from agisim_replay.core import earth  # noqa: E402
from agisim_replay.core.rotation import euler_to_dcm  # noqa: E402
from agisim_replay.errors import SourceError, UsageError  # noqa: E402
from agisim_replay.plugins import make_source  # noqa: E402

PKG_ROOT = Path(jsbsim.get_default_root_dir())
G0 = 9.80665


def _pieces(src: JsbsimSource) -> list:
    return [p for seg in src.segments() for p in seg.pieces]


# ------------------------------------------------------------------ specs and bad input
def test_registry_builds_the_source() -> None:
    src = make_source("jsbsim:c172x?duration=1", {"imu_rate_hz": 200.0})
    assert isinstance(src, JsbsimSource)
    assert src.describe()["kind"] == "aircraft"


@pytest.mark.parametrize(
    ("spec", "err", "words"),
    [
        ("jsbsim:nosuchplane", SourceError, "no JSBSim aircraft 'nosuchplane'"),
        ("jsbsim:no/such/script.xml", SourceError, "not found"),
        ("jsbsim:c310?altitude=3", UsageError, "unknown jsbsim: option"),
        ("jsbsim:c310?h=high", UsageError, "not a number"),
        ("jsbsim:c310?fdm_ratio=1.5", UsageError, "fdm_ratio"),
        ("jsbsim:c310?trim=sideways", UsageError, "trim="),
        ("jsbsim:c310?duration=-1", UsageError, "duration"),
        ("jsbsim:c310-paper?turn_start=150&turn_end=120", UsageError, "turn_start < turn_end"),
        ("jsbsim:", UsageError, "needs an aircraft"),
        ("jsbsim:c310-paper?lat=10", UsageError, "do not apply to jsbsim:c310-paper"),
        ("jsbsim:c310?bank=60", UsageError, "do not apply to a jsbsim: aircraft"),
        ("jsbsim:c310-paper?bank=x", UsageError, "not a number"),
    ],
)
def test_bad_specs_give_one_clear_error(spec: str, err: type, words: str) -> None:
    with pytest.raises(err, match=words.replace("?", r"\?")):
        JsbsimSource(spec, {"imu_rate_hz": 200.0})


def test_broken_script_is_a_source_error(tmp_path: Path) -> None:
    bad = tmp_path / "broken.xml"
    bad.write_text("<runscript><use aircraft='c310'")
    with pytest.raises(SourceError, match="could not load script"):
        JsbsimSource(f"jsbsim:{bad}", {})


@pytest.mark.parametrize("spec", ["jsbsim:scripts/c3104.xml?duration=0.5",
                                  "jsbsim:c310-paper?duration=0.5", "jsbsim:c310?duration=0.5",
                                  "jsbsim:c310?duration=0.5&speed=80"])
def test_jsbsim_prints_nothing_on_stdout(spec: str, capfd: pytest.CaptureFixture[str]) -> None:
    prev = jsbsim.get_logger()
    src = JsbsimSource(spec, {"imu_rate_hz": 200.0})
    _pieces(src)
    out = capfd.readouterr().out
    assert out == ""  # no banner, no <notify> kml, no trim report
    assert jsbsim.get_logger() is prev  # the caller's JSBSim logger is restored


# ------------------------------------------------------------------ streaming and grid
def test_pieces_join_exactly_on_the_imu_grid() -> None:
    src = JsbsimSource("jsbsim:c172x?duration=2.5&h=900&speed=55", {"imu_rate_hz": 100.0,
                                                                     "chunk_s": 1.0})
    f = src.flight
    assert f.ratio == 2 and f.fdm_rate_hz == 200.0  # >= 120 Hz for JSBSim, integer multiple
    segs = list(src.segments())
    assert len(segs) == 1 and segs[0].t0_ns == 0
    it = segs[0].pieces
    first = next(it)
    assert f.k == 200  # streaming: only one chunk has been flown so far
    pieces = [first, *it]
    assert pieces[0].t_start_s == 0.0 and pieces[-1].t_end_s == 2.5
    for a, b in zip(pieces, pieces[1:], strict=False):
        assert a.t_end_s == b.t_start_s
    for p in pieces:
        for t in (p.t_start_s, p.t_end_s):
            assert abs(t * 100.0 - round(t * 100.0)) < 1e-9  # boundaries on the IMU grid
        # knots are the FDM states at the IMU instants (FDM at 200 Hz, every 2nd step)
        assert np.allclose(np.diff(p.t_knots), 1 / 100.0, rtol=0, atol=1e-12)
    # the joins are continuous in every field (same FDM state on both sides)
    for a, b in zip(pieces, pieces[1:], strict=False):
        sa, sb = a.state(np.array([a.t_end_s])), b.state(np.array([b.t_start_s]))
        for name in ("r_e", "v_e", "a_e", "C_b_e", "omega_eb_b", "alpha_eb_b"):
            assert np.allclose(getattr(sa, name), getattr(sb, name), rtol=0, atol=1e-9), name
    with pytest.raises(SourceError, match="only be streamed once"):
        list(src.segments())


def test_fdm_ratio_option_and_epoch() -> None:
    src = JsbsimSource("jsbsim:c172x?duration=0.5&fdm_ratio=3&t0=1700000000",
                       {"imu_rate_hz": 200.0})
    assert src.flight.fdm_rate_hz == 600.0
    p = _pieces(src)[0]
    assert len(p.t_knots) == 0.5 * 200 + 1  # knots on the IMU grid
    assert src.flight.k == 0.5 * 600  # FDM steps flown
    assert next(iter([src.t0_ns])) == 1_700_000_000 * 10**9


# ------------------------------------------------------------------ frames and consistency
def test_state_matches_jsbsim_geodetic_ned_and_euler_outputs() -> None:
    """r_e, v_e, C_b_e agree with JSBSim's own lat/lon/height, NED velocity and Euler angles."""
    src = JsbsimSource("jsbsim:c172x?duration=1&h=800&speed=50&heading=70",
                       {"imu_rate_hz": 200.0})
    piece = _pieces(src)[-1]
    fdm = src.flight.fdm  # now at the last knot
    s = piece.state(np.array([piece.t_end_s]))
    lat, lon = fdm["position/lat-geod-rad"], fdm["position/long-gc-rad"]
    h = fdm["position/geod-alt-ft"] * FT
    # JSBSim's geodetic height is ellipsoidal WGS84: same ECEF point to its iteration tolerance
    r = earth.geodetic_to_ecef(np.array([lat]), np.array([lon]), np.array([h]))
    assert np.abs(s.r_e - r).max() < 1e-3
    assert abs(h - 800.0) < 30.0  # ic h is above the ellipsoid
    C_n_e = earth.C_n_e(np.array([lat]), np.array([lon]))[0]
    v_n = C_n_e.T @ s.v_e[0]
    v_ref = np.array([fdm[f"velocities/v-{a}-fps"] for a in ("north", "east", "down")]) * FT
    assert np.abs(v_n - v_ref).max() < 1e-9
    rpy = np.array([fdm["attitude/phi-rad"], fdm["attitude/theta-rad"], fdm["attitude/psi-rad"]])
    C_b_n = C_n_e.T @ s.C_b_e[0]
    assert np.abs(C_b_n - euler_to_dcm(rpy[None])[0]).max() < 1e-8
    assert abs(math.degrees(rpy[2]) - 70.0) < 2.0


def test_kinematics_are_consistent_with_the_fdm_steps() -> None:
    """Finite differences of JSBSim's positions and velocities match its velocities and
    accelerations (checks the frame conversions: a_e = C_b_e (uvw_dot + w x uvw))."""
    src = JsbsimSource("jsbsim:c172x?duration=3&h=800&speed=50&trim=none&roll=20",
                       {"imu_rate_hz": 200.0})
    pieces = _pieces(src)
    h = 1 / 200.0
    tk = np.concatenate([p.t_knots[:-1] for p in pieces])
    s = pieces[0].state(tk[:200])
    s2 = [p.state(p.t_knots[:-1]) for p in pieces]
    r = np.concatenate([x.r_e for x in s2])
    v = np.concatenate([x.v_e for x in s2])
    a = np.concatenate([x.a_e for x in s2])
    C = np.concatenate([x.C_b_e for x in s2])
    w = np.concatenate([x.omega_eb_b for x in s2])
    al = np.concatenate([x.alpha_eb_b for x in s2])
    assert len(s) == 200
    # central differences: truncation h²/6 |third derivative| (JSBSim's own integrators are
    # AB2/AB3: v and a of one step differ from the centred ones by O(h²) too)
    v_fd = (r[2:] - r[:-2]) / (2 * h)
    a_fd = (v[2:] - v[:-2]) / (2 * h)
    assert np.sqrt(np.mean((v_fd - v[1:-1]) ** 2)) < 1e-3 * np.sqrt(np.mean(v**2))
    assert np.sqrt(np.mean((a_fd - a[1:-1]) ** 2)) < 0.02 * np.sqrt(np.mean(a**2)) + 1e-3
    # attitude: JSBSim's rotational integrator is rectangular Euler, so the attitude change of
    # each step is the rate at its start (to the quaternion normalisation, ~(h|w|)³)
    dC = np.swapaxes(C[:-1], 1, 2) @ C[1:]
    phi = np.stack([dC[:, 2, 1] - dC[:, 1, 2], dC[:, 0, 2] - dC[:, 2, 0],
                    dC[:, 1, 0] - dC[:, 0, 1]], 1) / 2
    assert np.abs(phi / h - w[:-1]).max() < 1e-6
    assert np.abs((w[1:] - w[:-1]) / h - al[:-1]).max() < 1e-6  # same for the rates
    assert np.abs(w).max() > 1e-3  # the rolled, untrimmed start really moves


# ------------------------------------------------------------------ ground start, crash, NaN
def _max_acc_g(pieces: list, t_max: float) -> float:
    """Largest vertical (ellipsoid-normal) earth-relative acceleration up to t_max, in g."""
    t = np.arange(0, t_max, 1 / 200.0)
    st = [p.state(t[(t >= p.t_start_s) & (t < p.t_end_s)]) for p in pieces]
    r = np.concatenate([s.r_e for s in st])
    a = np.concatenate([s.a_e for s in st])
    lat, lon, _ = earth.ecef_to_geodetic(r)
    down = earth.C_n_e(lat, lon)[:, :, 2]
    return float(np.abs(np.sum(a * down, axis=1)).max() / G0)


def test_ground_start_has_no_initialisation_spike() -> None:
    # the package script drops the C310 from 29.5 ft onto its gear (ellington ICs) ...
    script = _pieces(JsbsimSource("jsbsim:scripts/c3104.xml?duration=3", {"imu_rate_hz": 200.0}))
    assert _max_acc_g(script, 3.0) > 5.0
    # ... ground trim starts it at rest on the gear: no vertical transient (the take-off roll
    # accelerates it horizontally from 0.25 s on)
    src = JsbsimSource("jsbsim:scripts/c3104.xml?duration=3&trim=ground", {"imu_rate_hz": 200.0})
    assert _max_acc_g(_pieces(src), 3.0) < 0.02
    ground = JsbsimSource("jsbsim:c310?ground=1&duration=2", {"imu_rate_hz": 200.0})
    assert _max_acc_g(_pieces(ground), 2.0) < 0.02


def test_crash_stops_cleanly_with_a_message(caplog: pytest.LogCaptureFixture) -> None:
    spec = "jsbsim:c310?agl=150&speed=80&pitch=-45&trim=none&duration=20"
    src = JsbsimSource(spec, {"imu_rate_hz": 200.0})
    with caplog.at_level(logging.WARNING, logger="agisim_replay.jsbsim"):
        pieces = _pieces(src)
    reason = src.describe()["stop_reason"]
    assert "crashed" in reason
    assert "crashed" in caplog.text
    end = pieces[-1].t_end_s
    assert 1.0 < end < 5.0  # 150 m at ~57 m/s down
    assert abs(end * 200 - round(end * 200)) < 1e-9  # stops on the IMU grid
    st = pieces[-1].state(np.array([end]))
    assert np.isfinite(st.r_e).all() and np.isfinite(st.a_e).all()
    with pytest.raises(SourceError, match="crashed"):
        _pieces(JsbsimSource(spec, {"imu_rate_hz": 200.0, "strict": True}))


def test_nan_state_stops_cleanly() -> None:
    src = JsbsimSource("jsbsim:c172x?duration=5&h=900&speed=50", {"imu_rate_hz": 200.0})
    pieces = src.segments().__next__().pieces
    first = next(pieces)
    src.flight.fdm["fcs/elevator-cmd-norm"] = float("nan")  # poisons the aerodynamics
    rest = list(pieces)
    assert "NaN" in src.describe()["stop_reason"]
    assert first.t_end_s == 1.0 and all(np.isfinite(p.state(p.t_knots).r_e).all() for p in rest)


def test_script_end_ends_the_stream(tmp_path: Path) -> None:
    script = tmp_path / "short.xml"
    script.write_text(
        '<?xml version="1.0"?>\n<runscript name="short">\n'
        '  <use aircraft="c172x" initialize="reset01"/>\n'
        '  <run start="0.0" end="1.5" dt="0.01"/>\n</runscript>\n'
    )
    src = JsbsimSource(f"jsbsim:{script}?duration=10", {"imu_rate_hz": 200.0})
    pieces = _pieces(src)
    assert abs(pieces[-1].t_end_s - 1.5) <= 0.01
    assert "script ended" in src.describe()["stop_reason"]
    # without a duration the script's own end time is the duration
    assert JsbsimSource(f"jsbsim:{script}", {}).flight.duration_s == 1.5


def test_user_jsbsim_root(tmp_path: Path) -> None:
    """A root with only aircraft/ (engines and systems fall back to the package's)."""
    shutil.copytree(PKG_ROOT / "aircraft" / "c172x", tmp_path / "aircraft" / "myplane")
    (tmp_path / "aircraft" / "myplane" / "c172x.xml").rename(
        tmp_path / "aircraft" / "myplane" / "myplane.xml")
    src = JsbsimSource("jsbsim:myplane?duration=0.5", {"jsbsim_root": str(tmp_path)})
    assert _pieces(src)[-1].t_end_s == 0.5
    with pytest.raises(SourceError, match="no JSBSim aircraft 'c310'"):
        JsbsimSource("jsbsim:c310", {"jsbsim_root": str(tmp_path)})
    with pytest.raises(SourceError, match="not a directory"):
        JsbsimSource("jsbsim:c310", {"jsbsim_root": str(tmp_path / "nope")})


def test_aircraft_default_is_trimmed_straight_and_level() -> None:
    src = JsbsimSource("jsbsim:c310?duration=10", {"imu_rate_hz": 200.0})
    pieces = _pieces(src)
    t = np.array([0.0, 5.0, 10.0])
    st = [p.state(t[(t >= p.t_start_s) & (t <= p.t_end_s)]) for p in pieces]
    r = np.concatenate([s.r_e for s in st])
    v = np.concatenate([s.v_e for s in st])
    _, _, h = earth.ecef_to_geodetic(r)
    assert "trim" not in src.describe()  # JSBSim's full trim converged
    assert np.abs(h - 1000.0).max() < 2.0  # defaults: 1000 m above the ellipsoid
    assert np.abs(np.linalg.norm(v, axis=1) - 60.0).max() < 0.5  # 60 m/s true airspeed


def test_trim_failure_falls_back_or_errors(caplog: pytest.LogCaptureFixture) -> None:
    # the C310's propeller model gives no trimmable thrust at 80 m/s and 1000 m
    with caplog.at_level(logging.WARNING, logger="agisim_replay.jsbsim"):
        src = JsbsimSource("jsbsim:c310?duration=1&speed=80", {"imu_rate_hz": 200.0})
    # the full trim is retried as a longitudinal one before the untrimmed fallback
    assert "no trim of c310 converged (full: " in caplog.text and "; longitudinal: " in caplog.text
    assert "untrimmed" in src.describe()["trim"]
    with pytest.raises(SourceError, match="full trim of c310 failed"):
        JsbsimSource("jsbsim:c310?duration=1&speed=80&trim=full", {"imu_rate_hz": 200.0})


def test_streaming_keeps_no_past_pieces() -> None:
    """Bounded memory: the source holds no reference to pieces already handed out."""
    import gc
    import weakref

    src = JsbsimSource("jsbsim:c172x?duration=5", {"imu_rate_hz": 200.0})
    refs = []
    for seg in src.segments():
        for piece in seg.pieces:
            refs.append(weakref.ref(piece))
            del piece
    gc.collect()
    assert len(refs) == 5 and all(r() is None for r in refs)


def test_jsbsim_output_directives_write_nothing(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """c172x.xml and c1721.xml declare CSV <output>s: nothing may land in the cwd."""
    monkeypatch.chdir(tmp_path)
    for spec in ("jsbsim:c172x?duration=1", "jsbsim:scripts/c1721.xml?duration=1"):
        src = JsbsimSource(spec, {"imu_rate_hz": 200.0})
        outdir = Path(src.flight._outdir)
        _pieces(src)
        src.close()
        assert not outdir.exists()
    assert list(tmp_path.iterdir()) == []
