"""``agisim-replay validate``: Table 4 text and JSON, report folder, determinism, errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/ -> helpers

from helpers.html import image_sources  # noqa: E402

from agisim_replay.cli import main
from agisim_replay.validation import RMSE_KEYS

SRC = "synthetic:turn?duration=40"


def test_json_and_report(tmp_path, capsys):
    import matplotlib.image as mpimg

    rep = tmp_path / "rep"
    rc = main(["validate", SRC, "--seeds", "2", "--json", "--report", str(rep)])
    out = capsys.readouterr().out
    assert rc == 0
    res = json.loads(out)
    for case in ("gimbal_on", "gimbal_off"):
        rm = res[case]["rmse"]
        assert set(rm) == set(RMSE_KEYS)
        assert all(np.isfinite(v) and v > 0 for v in rm.values())
        assert len(res[case]["rmse_per_seed"]) == 2
        # mean of the per-seed values
        for k in RMSE_KEYS:
            assert rm[k] == pytest.approx(np.mean([r[k] for r in res[case]["rmse_per_seed"]]))
        assert res[case]["rmse_sd"]["pos_n_m"] >= 0
        # the paper's value ranked among the seeds: % of seeds below it
        for k in RMSE_KEYS:
            below = np.mean([r[k] < res[case]["paper_rmse"][k] for r in res[case]["rmse_per_seed"]])
            assert res[case]["paper_percentile"][k] == pytest.approx(100 * below)
    assert res["settings"]["seeds"] == [0, 1]
    assert res["settings"]["gnss"]["rate_hz"] == 2.0
    assert res["settings"]["filter"]["pos_meas_sd_m"] == 2.5
    # gimbal ON and OFF see different IMU signals, so their results differ
    assert res["gimbal_on"]["rmse"] != res["gimbal_off"]["rmse"]

    page = (rep / "index.html").read_text(encoding="utf-8")
    srcs = image_sources(page)
    assert len(srcs) >= 4
    for src in srcs:
        img = mpimg.imread(rep / src)            # exists and decodes as PNG
        assert img.shape[0] > 100 and float(np.std(img[..., :3])) > 0.01
    assert "Table 4" in page and "paper" in page
    assert json.loads((rep / "summary.json").read_text()) == res


def test_text_table_is_deterministic(capsys):
    assert main(["validate", SRC, "--seeds", "1", "--seed", "3"]) == 0
    first = capsys.readouterr().out
    assert main(["validate", SRC, "--seeds", "1", "--seed", "3"]) == 0
    assert capsys.readouterr().out == first
    lines = first.splitlines()
    assert lines[0].startswith("Table 4")
    assert sum(line.startswith(("OFF", "ON")) for line in lines) == 6   # ours, paper, percentile, each


def test_existing_report_refused(tmp_path, capsys):
    (tmp_path / "rep").mkdir()
    rc = main(["validate", "synthetic:turn?duration=5", "--seeds", "1",
               "--report", str(tmp_path / "rep")])
    err = capsys.readouterr().err
    assert rc == 1 and "exists" in err and err.count("\n") == 1


@pytest.mark.parametrize("argv, code, text", [
    (["--seeds", "0"], 2, "--seeds"),
    (["--gnss-rate", "0"], 2, "rate_hz"),
])
def test_bad_arguments(argv, code, text, capsys):
    rc = main(["validate", "synthetic:turn?duration=5", *argv])
    err = capsys.readouterr().err
    assert rc == code and text in err and err.startswith("agisim-replay: error:")


def test_too_short_for_two_fixes(capsys):
    rc = main(["validate", "synthetic:turn?duration=0.6", "--seeds", "1"])
    err = capsys.readouterr().err
    assert rc == 1 and "GNSS epochs" in err and err.count("\n") == 1
