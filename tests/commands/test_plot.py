"""``agisim-replay plot``: CSV, NPZ and MCAP outputs render to a PNG (decoded, not blank) or HTML."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np
import pytest

from agisim_replay.cli import main
from agisim_replay.commands.run_output import load_run
from agisim_replay.pipeline import RunConfig, run


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("plot")
    out = {k: d / f"run.{k}" for k in ("csv", "npz", "mcap")}
    run(RunConfig(source="synthetic:turn?duration=8", outputs=[str(p) for p in out.values()],
                  gimbal="point:32.0,52.04,0", imu="paper-table2", quiet=True))
    return out


def _decoded(png: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return mpimg.imread(png)


def _not_blank(img: np.ndarray) -> None:
    rgb = img[..., :3]
    assert img.shape[0] > 500 and img.shape[1] > 800
    assert float(np.std(rgb)) > 0.05  # not one colour
    # coloured line pixels (the simulated signals: red, green, blue), not only black text on white
    saturation = rgb.max(axis=2) - rgb.min(axis=2)
    assert np.mean(saturation > 0.3) > 0.002


@pytest.mark.parametrize("kind", ["csv", "npz", "mcap"])
def test_plot_renders_every_output_kind(kind: str, outputs: dict[str, Path], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / f"{kind}.png"
    assert main(["plot", str(outputs[kind]), "--out", str(png)]) == 0
    assert f"wrote {png}" in capsys.readouterr().out
    _not_blank(_decoded(png))
    assert not list(tmp_path.glob("*.partial"))


def test_mcap_reads_back_as_the_csv(outputs: dict[str, Path]) -> None:
    """The MCAP is read through its ROS messages (FLU) and turned back into FRD: the measured
    signals equal the CSV's to float64 (ROS Imu carries float64)."""
    a, b = load_run(str(outputs["csv"])), load_run(str(outputs["mcap"]))
    np.testing.assert_allclose(b.f, a.f, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.t_s - b.t_s[0], a.t_s - a.t_s[0], atol=1e-9)
    # truth at its own (lower) rate: the CSV's truth at the same instants
    i = np.searchsorted(a.t_s - a.t_s[0], b.t_true_s - b.t_s[0] - 1e-9)
    np.testing.assert_allclose(b.true_f, a.true_f[i], atol=1e-12)


def test_plot_html_embeds_the_picture_and_the_summary(outputs: dict[str, Path], tmp_path: Path) -> None:
    page = tmp_path / "run.html"
    assert main(["plot", str(outputs["npz"]), "--out", str(page)]) == 0
    text = page.read_text(encoding="utf-8")
    assert "rows:" in text and "pointing error" in text
    data = re.search(r'src="data:image/png;base64,([^"]+)"', text).group(1)
    png = tmp_path / "embedded.png"
    png.write_bytes(base64.b64decode(data))
    _not_blank(_decoded(png))


def test_plot_refuses_bad_targets(outputs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "x.png"
    png.write_bytes(b"keep")
    assert main(["plot", str(outputs["csv"]), "--out", str(png)]) == 1
    assert png.read_bytes() == b"keep"
    assert main(["plot", str(outputs["csv"]), "--out", str(tmp_path / "x.jpg")]) == 2
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["plot", str(bad)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("agisim-replay: error:") and "not an agisim-replay output" in err[-1]
