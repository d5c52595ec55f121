"""Report folder: plots are real PNGs that decode, index.html references only existing images,
the folder appears atomically and is not overwritten unless asked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agisim_replay.errors import SinkError
from agisim_replay.validation.report import (
    detect_events,
    plot_allan,
    report_dir,
    write_allan_report,
)

from helpers.html import image_sources


def check_report(folder: Path) -> list[str]:
    """Every <img> in index.html exists, is a PNG that decodes to a non-blank image."""
    import matplotlib.image as mpimg

    page = (folder / "index.html").read_text(encoding="utf-8")
    assert page.lstrip().lower().startswith("<!doctype html>") and "</html>" in page
    srcs = image_sources(page)
    assert srcs, "no images referenced"
    for src in srcs:
        f = folder / src
        assert f.is_file(), src
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", src
        img = mpimg.imread(f)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert float(np.std(img[..., :3])) > 0.01, f"{src} looks blank"
    return srcs


def test_allan_report(tmp_path):
    rng = np.random.default_rng(0)
    tau = np.logspace(-2, 2, 30)
    ad = 1e-3 / np.sqrt(tau)[:, None] * (1 + 0.01 * rng.standard_normal((30, 3)))
    out = write_allan_report(tmp_path / "rep", tau=tau, adev_f=ad, adev_w=ad * 1e-3,
                             table_headers=["a", "b"], table_rows=[["1", "<2>"]],
                             summary={"x": 1}, title="t")
    srcs = check_report(out)
    assert srcs == ["allan.png"]
    page = (out / "index.html").read_text()
    assert "&lt;2&gt;" in page           # table cells are escaped
    assert not (tmp_path / "rep.partial").exists()
    with pytest.raises(SinkError, match="exists"):
        write_allan_report(tmp_path / "rep", tau=tau, adev_f=ad, adev_w=ad, table_headers=[],
                           table_rows=[], summary={}, title="t")
    write_allan_report(tmp_path / "rep", tau=tau, adev_f=ad, adev_w=ad, table_headers=[],
                       table_rows=[], summary={}, title="t", overwrite=True)


def test_failed_report_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with report_dir(tmp_path / "r") as tmp:
            plot_allan(tmp / "x.png", np.array([1.0, 2.0]), np.ones((2, 3)), np.ones((2, 3)), "t")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_detect_events_on_a_takeoff_climb_turn():
    t = np.arange(0, 200, 0.1)
    climb = np.where((t > 20) & (t < 60), 5.0, 0.0)
    v_n = np.stack([np.full_like(t, 50.0), 0 * t, -climb], 1)
    yaw = np.where(t < 110, 0.0, np.where(t < 140, np.deg2rad(10) * (t - 110), np.deg2rad(300)))
    C = np.zeros((len(t), 3, 3))
    C[:, 0, 0], C[:, 0, 1], C[:, 1, 0], C[:, 1, 1], C[:, 2, 2] = (
        np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw), 1)
    ev = detect_events(t, v_n, C)
    assert ev["ascent_start"] == pytest.approx(20.0, abs=0.2)
    assert ev["cruise_start"] == pytest.approx(60.0, abs=0.2)
    assert ev["turn_start"] == pytest.approx(110.0, abs=0.3)
    assert ev["turn_end"] == pytest.approx(140.0, abs=0.3)
