"""``agisim-replay validate``: Table 4 text and JSON, report folder, determinism, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agisim_replay.cli import main
from agisim_replay.validation import RMSE_KEYS

from helpers.html import image_sources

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
        # the paper's Table 4 belongs to its own flight: not shown beside a synthetic turn
        assert not {"paper_rmse", "ratio_to_paper", "paper_percentile"} & set(res[case])
    assert res["paper_flight"] is False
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
    assert "not shown for this source" in page and "paper's percentile" not in page
    assert "±3σ" in page and "residuals" in page
    assert json.loads((rep / "summary.json").read_text()) == res


def test_text_table_is_deterministic(capsys):
    assert main(["validate", SRC, "--seeds", "1", "--seed", "3"]) == 0
    first = capsys.readouterr().out
    assert main(["validate", SRC, "--seeds", "1", "--seed", "3"]) == 0
    assert capsys.readouterr().out == first
    lines = first.splitlines()
    assert lines[0].startswith("navigation RMSE (Table 4 quantities)")
    assert "not shown" in lines[1]
    assert sum(line.startswith(("OFF", "ON")) for line in lines) == 2   # ours only: not the paper's flight


def test_paper_rows_only_for_the_paper_flight():
    from agisim_replay.commands.validate import is_paper_flight, table
    from agisim_replay.validation import PAPER_TABLE4

    assert is_paper_flight("jsbsim:c310-paper") and not is_paper_flight("jsbsim:c310-paper?bank=30")
    res = {k: 1e-3 for k in RMSE_KEYS}
    base = {"rmse": res, "rmse_sd": res}
    paper = {**base, "paper_percentile": dict.fromkeys(RMSE_KEYS, 50.0)}
    for case, n_rows in ((paper, 6), (base, 2)):
        summary = {"gimbal_on": case, "gimbal_off": case, "settings": {"seeds": [0, 1]}}
        _, rows = table(summary)
        assert len(rows) == n_rows
    _, rows = table({"gimbal_on": paper, "gimbal_off": paper, "settings": {"seeds": [0, 1]}})
    assert rows[1][1] == "paper" and rows[1][2] == f"{PAPER_TABLE4['gimbal_off']['heading_rad'] * 1e3:.3f}"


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
