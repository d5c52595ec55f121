"""Virtual GNSS: epochs, determinism, chunk invariance, error statistics, lever arm, latency."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agisim_replay.records import ImuChunk, ImuSignals, PoseTruth
from agisim_replay.validation import ins_gnss as ig
from agisim_replay.validation.gnss import (
    GnssConfig,
    epoch_samples,
    gnss_extra,
    gnss_from_chunk,
    satellite_positions,
    virtual_gnss,
)


def _track(duration_s=60.0, rate_hz=100.0, yaw_rate=0.0):
    """Straight-and-level 50 m/s north at 45° N, 1000 m, optionally yawing at yaw_rate."""
    t = np.arange(1, int(duration_s * rate_hz) + 1) / rate_hz
    dt = np.full(len(t), 1 / rate_hz)
    lat0, lon0, h0 = np.deg2rad(45.0), np.deg2rad(7.0), 1000.0
    rn = ig.R_0 * (1 - ig.ECC**2) / (1 - (ig.ECC * np.sin(lat0)) ** 2) ** 1.5
    lat = lat0 + 50.0 * t / (rn + h0)
    lon = np.full(len(t), lon0)
    h = np.full(len(t), h0)
    v_n = np.tile([50.0, 0.0, 0.0], (len(t), 1))
    yaw = yaw_rate * t
    c, s = np.cos(yaw), np.sin(yaw)
    C = np.zeros((len(t), 3, 3))
    C[:, 0, 0], C[:, 0, 1], C[:, 1, 0], C[:, 1, 1], C[:, 2, 2] = c, -s, s, c, 1.0
    return t, dt, lat, lon, h, v_n, C


def _chunk(t, dt, lat, lon, h, v_n, C):
    z = np.zeros((len(t), 3))
    sig = ImuSignals(z, z, z, z)
    pose = PoseTruth(lat, lon, h, v_n, C, z)
    return ImuChunk(0, t, dt, sig, sig, pose, pose, z)


def test_epochs_at_rate_and_on_imu_samples():
    t, dt, *_ = _track(10.0, 200.0)
    idx, k = epoch_samples(t, dt, 2.0)
    # (0, 10] s at 2 Hz: fixes at 0.5, 1.0, ..., 10.0 -> 20 epochs, each on an IMU sample
    assert len(idx) == 20
    np.testing.assert_allclose(t[idx], k / 2.0, atol=1e-9)
    assert np.all(np.diff(k) == 1)


def test_error_free_fix_equals_truth():
    t, dt, lat, lon, h, v_n, C = _track()
    fx = virtual_gnss(t, dt, lat, lon, h, v_n, config=GnssConfig().error_free(), seed=3)
    # only the geodetic round trip separates them (< 1 mm, 1e-10 rad)
    np.testing.assert_allclose(fx.lat_rad, lat[fx.idx], atol=1e-10)
    np.testing.assert_allclose(fx.h_m, h[fx.idx], atol=1e-3)
    np.testing.assert_allclose(fx.v_n, v_n[fx.idx], atol=1e-9)
    assert np.all(fx.n_sat >= 4)


@pytest.mark.parametrize("model", ["ls", "white"])
def test_deterministic_and_chunk_invariant(model):
    t, dt, lat, lon, h, v_n, C = _track(30.0)
    cfg = GnssConfig(model=model)
    one = virtual_gnss(t, dt, lat, lon, h, v_n, config=cfg, seed=11)
    again = virtual_gnss(t, dt, lat, lon, h, v_n, config=cfg, seed=11)
    np.testing.assert_array_equal(one.r_e, again.r_e)
    cut = 1234  # not on an epoch boundary
    a = virtual_gnss(t[:cut], dt[:cut], lat[:cut], lon[:cut], h[:cut], v_n[:cut], config=cfg,
                     seed=11)
    b = virtual_gnss(t[cut:], dt[cut:], lat[cut:], lon[cut:], h[cut:], v_n[cut:], config=cfg,
                     seed=11)
    np.testing.assert_array_equal(np.concatenate([a.k, b.k]), one.k)
    np.testing.assert_array_equal(np.concatenate([a.r_e, b.r_e]), one.r_e)
    np.testing.assert_array_equal(np.concatenate([a.v_e, b.v_e]), one.v_e)
    other = virtual_gnss(t, dt, lat, lon, h, v_n, config=cfg, seed=12)
    assert np.max(np.abs(other.r_e - one.r_e)) > 0.1  # metre-level errors differ (allclose on ECEF metres would not see it)


def test_white_model_statistics():
    t, dt, lat, lon, h, v_n, C = _track(1000.0, 10.0)
    cfg = GnssConfig(model="white", pos_sd_m=(1.0, 2.0, 3.0), vel_sd_mps=0.05)
    fx = virtual_gnss(t, dt, lat, lon, h, v_n, config=cfg, seed=5)
    C_en = np.swapaxes(ig.C_n_e(lat[fx.idx], lon[fx.idx]), -1, -2)
    d = np.einsum("kij,kj->ki", C_en, fx.r_e - ig.geodetic_to_ecef(lat, lon, h)[fx.idx])
    # 2000 epochs: a sample SD is within ~1.6 % (1/sqrt(2N)) of the truth; allow 8 %
    np.testing.assert_allclose(d.std(axis=0), [1.0, 2.0, 3.0], rtol=0.08)
    dv = fx.v_n - v_n[fx.idx]
    np.testing.assert_allclose(dv.std(axis=0), [0.05] * 3, rtol=0.08)
    assert np.all(np.abs(d.mean(axis=0)) < 4 * np.array([1.0, 2.0, 3.0]) / np.sqrt(len(d)))


def test_ls_model_code_noise_follows_dop():
    """With only white code noise, the fix covariance is sigma² (HᵀH)⁻¹ (the LS projection)."""
    t, dt, lat, lon, h, v_n, C = _track(600.0, 10.0)
    cfg = replace(GnssConfig().error_free(), code_sd_m=1.0)
    fx = virtual_gnss(t, dt, lat, lon, h, v_n, config=cfg, seed=2)
    r_true = ig.geodetic_to_ecef(lat, lon, h)[fx.idx]
    err = fx.r_e - r_true
    sat = satellite_positions(fx.t_valid_s, cfg)
    u = sat - r_true[:, None]
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    C_en = np.swapaxes(ig.C_n_e(lat[fx.idx], lon[fx.idx]), -1, -2)
    el = np.arcsin(-np.einsum("mij,msj->msi", C_en, u)[..., 2])
    vis = el >= np.deg2rad(cfg.mask_angle_deg)
    H = np.concatenate([-u, np.ones(u.shape[:-1] + (1,))], -1) * vis[..., None]
    pdop2 = np.trace(np.linalg.inv(np.swapaxes(H, -1, -2) @ H)[:, :3, :3], axis1=1, axis2=2)
    # 1200 epochs of independent noise: mean squared error within ~6 % of the mean PDOP²
    assert np.mean(np.sum(err**2, axis=1)) == pytest.approx(np.mean(pdop2), rel=0.12)
    assert 5 <= fx.n_sat.min() and fx.n_sat.max() <= 16


def test_ls_model_biases_are_slow():
    """Satellite biases dominate: the position error hardly changes between 2 Hz epochs."""
    t, dt, lat, lon, h, v_n, C = _track(60.0, 100.0)
    cfg = replace(GnssConfig(), code_sd_m=0.0)
    fx = virtual_gnss(t, dt, lat, lon, h, v_n, config=cfg, seed=9)
    err = fx.r_e - ig.geodetic_to_ecef(lat, lon, h)[fx.idx]
    steps = np.linalg.norm(np.diff(err, axis=0), axis=1)
    same_set = np.diff(fx.n_sat) == 0
    assert np.linalg.norm(err, axis=1).mean() > 0.5         # metre-level biases present
    assert np.max(steps[same_set]) < 0.05                    # geometry change only, cm/epoch


def test_lever_arm_on_a_yawing_airframe():
    w = 0.2
    t, dt, lat, lon, h, v_n, C = _track(20.0, 100.0, yaw_rate=w)
    l_b = (2.0, 0.0, -1.0)
    cfg = replace(GnssConfig().error_free(), lever_arm_bc_m=l_b)
    ch = _chunk(t, dt, lat, lon, h, v_n, C)
    fx = gnss_from_chunk(ch, cfg, seed=0)
    r_b = ig.geodetic_to_ecef(lat, lon, h)[fx.idx]
    C_ne = ig.C_n_e(lat[fx.idx], lon[fx.idx])
    d_n = np.einsum("kji,kj->ki", C_ne, fx.r_e - r_b)
    expect_n = np.einsum("kij,j->ki", C[fx.idx], np.array(l_b))
    np.testing.assert_allclose(d_n, expect_n, atol=1e-3)
    # v = v_b + C_b_n (omega × l): yaw rate w about z -> [0, 2w, 0] in b (level airframe);
    # the earth/transport-rate part of d/dt C_b_e is ~1e-4 m/s here and is included by the
    # finite difference: compare at 1e-3 m/s (central differences err ~ (w dt)² |l| w).
    dv_n = fx.v_n - v_n[fx.idx]
    expect_v = np.einsum("kij,j->ki", C[fx.idx], np.cross([0, 0, w], l_b))
    inner = slice(1, -1)
    np.testing.assert_allclose(dv_n[inner], expect_v[inner], atol=1e-3)


def test_latency_and_extra_columns():
    t, dt, lat, lon, h, v_n, C = _track(10.0, 100.0)
    ch = _chunk(t, dt, lat, lon, h, v_n, C)
    cfg = GnssConfig(latency_s=0.12)
    fx = gnss_from_chunk(ch, cfg, seed=1)
    np.testing.assert_allclose(fx.t_avail_s - fx.t_valid_s, 0.12)
    ex = gnss_extra(ch, cfg, seed=1)
    rows = np.nonzero(ex["gnss_valid"])[0]
    # delivered on the first sample at/after availability; the last fix (10.0 + 0.12 s) falls
    # beyond the stream
    assert len(rows) == len(fx.idx) - 1
    np.testing.assert_allclose(t[rows], fx.t_avail_s[:-1], atol=1e-9)
    np.testing.assert_allclose(ex["gnss_t_valid_s"][rows], fx.t_valid_s[:-1])
    assert np.all(np.isnan(ex["gnss_lat_rad"][~ex["gnss_valid"]]))
    assert ex["gnss_v_n"].shape == (len(t), 3)


@pytest.mark.parametrize("kw", [dict(rate_hz=0.0), dict(model="rtk"), dict(latency_s=-1.0),
                                dict(pos_sd_m=(-1.0, 1.0, 1.0))])
def test_bad_config(kw):
    with pytest.raises(ValueError):
        GnssConfig(**kw)


def test_stream_carries_late_fixes_across_chunks():
    from agisim_replay.validation.gnss import EXTRA_KEYS, GnssStream

    t, dt, lat, lon, h, v_n, C = _track(12.0, 100.0)
    ch = _chunk(t, dt, lat, lon, h, v_n, C)
    cfg = GnssConfig(latency_s=0.3)
    whole = GnssStream(cfg, seed=2).extra(ch)
    st = GnssStream(cfg, seed=2)
    parts = [st.extra(ch.take(slice(a, b))) for a, b in ((0, 333), (333, 700), (700, len(t)))]
    for key in EXTRA_KEYS:
        np.testing.assert_array_equal(np.concatenate([p[key] for p in parts]), whole[key])
    # 24 fixes (0.5 .. 12.0 s); the last one (available at 12.3 s) is still pending
    assert whole["gnss_valid"].sum() == 23


@pytest.mark.parametrize("model", ["ls", "white"])
def test_reported_variances_equal_the_spread_over_seeds(model):
    """pos_var_n is the variance of the fix error at an epoch over independent runs (seeds):
    the Monte Carlo spread of 1000 seeds agrees per axis. For "ls" this checks the propagation
    G diag(σ²) Gᵀ of every ranging-error term (biases included: they differ between seeds)."""
    t, dt, lat, lon, h, v_n, C = _track(2.0, 10.0)
    cfg = GnssConfig(model=model, pos_sd_m=(1.0, 2.0, 3.0))
    n = 1000
    err_n = np.empty((n, 3))
    for s in range(n):
        fx = virtual_gnss(t[:6], dt[:6], lat[:6], lon[:6], h[:6], v_n[:6], config=cfg, seed=s)
        i = int(fx.idx[0])
        C_en = ig.C_n_e(lat[i], lon[i]).T
        err_n[s] = C_en @ (fx.r_e[0] - ig.geodetic_to_ecef(lat[i], lon[i], h[i]))
    var = fx.pos_var_n[0]
    # same epoch and geometry in every seed, so every run reports the same variances
    assert np.all(var > 0.1)
    # the sample variance of 1000 normal draws has a relative SD of sqrt(2/999) = 4.5 %: 4 SD
    np.testing.assert_allclose(err_n.var(axis=0), var, rtol=0.18)
    if model == "white":
        np.testing.assert_array_equal(var, [1.0, 4.0, 9.0])
    else:
        assert var[2] > var[0] and var[2] > var[1]  # vertical worse than horizontal (VDOP > HDOP)
    free = virtual_gnss(t, dt, lat, lon, h, v_n, config=cfg.error_free(), seed=0)
    assert np.all(free.pos_var_n == 0)
