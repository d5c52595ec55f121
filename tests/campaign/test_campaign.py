"""Campaigns on a real Dask cluster of worker processes (LocalCluster, processes=True).

* the issue's plan, as written, gives one row per run with every column;
* 2 logs × 3 seeds × 2 IMU presets: the 12 rows hold exactly the metrics of 12 single runs
  made one by one, and the kept outputs are bitwise those of ``agisim-replay SOURCE --out``;
* a worker killed mid-campaign: its runs are retried and the campaign completes; a run whose
  worker keeps dying is recorded as failed (bounded retries);
* SIGINT the command: the finished runs are kept, ``--resume`` runs only the missing ones;
* bad sources (missing, corrupt) fail their own rows with one clear line; a URL source is
  downloaded by the worker;
* ``validate --seeds`` on the cluster equals the re-seeded flights of the old validate.
"""

from __future__ import annotations

import functools
import http.server
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

pytest.importorskip("distributed")
pq = pytest.importorskip("pyarrow.parquet")

from agisim_replay.campaign import EngineOptions, load_plan, plan_from_dict, run_campaign  # noqa: E402
from agisim_replay.campaign.journal import JOURNAL, JournalWriter, read_journal  # noqa: E402
from agisim_replay.campaign.metrics import compute_metrics  # noqa: E402
from agisim_replay.cli import main, run_config  # noqa: E402
from agisim_replay.errors import InputError  # noqa: E402
from agisim_replay.pipeline import make_run_source, simulate  # noqa: E402

from test_dataflash import rocking_log  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
C310 = ROOT / "samples" / "c310_paper.tlog"
ISSUE_PLAN = """\
[base]            # any single-run option, as in --config
imu_rate_hz = 100
[matrix]          # the cartesian product of these lists
source = ["synthetic:turn?duration=30", "synthetic:straight?duration=30"]
seed = [0, 1, 2]
imu = ["paper-table2", "tactical"]
"""


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """Two single-threaded worker processes; a run may see one worker death (retried once)."""
    import dask
    from distributed import Client, LocalCluster

    os.environ["AGISIM_REPLAY_CACHE"] = str(tmp_path_factory.mktemp("downloads"))  # inherited by the workers
    from agisim_replay.campaign.engine import WORKER_CONFIG

    with dask.config.set({**WORKER_CONFIG, "distributed.scheduler.allowed-failures": 1}):
        lc = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", scheduler_port=0,
                          dashboard_address=None, worker_dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(lc)
    yield lc, client
    client.close()
    lc.close()


def _engine(cluster: Any) -> EngineOptions:
    return EngineOptions(scheduler=cluster[0].scheduler_address)


def _table(folder: Path) -> list[dict[str, Any]]:
    return pq.read_table(folder / "results.parquet").to_pylist()


def _pids(client: Any) -> dict[str, int]:
    """Worker address -> process id of every live worker (retried while one is restarting)."""
    for _ in range(200):
        try:
            return client.run(os.getpid)
        except Exception:  # noqa: BLE001 - a worker that died a moment ago is still listed
            time.sleep(0.1)
    raise AssertionError("the cluster's workers do not answer")


def _settle(client: Any) -> None:
    """Both workers up and answering (after a test that killed some)."""
    client.wait_for_workers(2, timeout=180)
    t_end = time.monotonic() + 180
    while len(_pids(client)) < 2 and time.monotonic() < t_end:
        time.sleep(0.2)


def _kill_when_processing(client: Any, want: Any, not_pid: int | None = None, timeout_s: float = 300.0) -> tuple[int, list[str]]:
    """SIGKILL the worker process that is running a task matching ``want`` (not process ``not_pid``)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        pids = _pids(client)
        for addr, keys in client.processing().items():
            keys = [str(k) for k in keys if want(str(k))]
            if keys and addr in pids and pids[addr] != not_pid:
                time.sleep(0.3)  # inside the run, not before it
                # the tasks it holds now (one may have ended in the 0.3 s: on a fast machine a run
                # takes well under a second), read just before the kill
                now = [str(k) for k in client.processing().get(addr, ()) if want(str(k))]
                if not now:
                    continue
                os.kill(pids[addr], signal.SIGKILL)
                return pids[addr], now
        time.sleep(0.05)
    raise AssertionError("no worker ever ran the task")


def _in_thread(fn: Any) -> tuple[threading.Thread, dict[str, Any]]:
    out: dict[str, Any] = {}

    def target() -> None:
        try:
            out["result"] = fn()
        except BaseException as err:  # noqa: BLE001 - handed to the test
            out["error"] = err

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, out


def test_the_issues_plan_as_written(cluster: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text(ISSUE_PLAN)
    rc = main(["campaign", str(plan_path), "--out", str(tmp_path / "c"), "--scheduler", cluster[0].scheduler_address])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "12 ok, 0 failed" in err and "campaign: 12/12 runs done, 0 failed" in err
    rows = _table(tmp_path / "c")
    assert len(rows) == 12
    assert [(r["source"], r["seed"], r["imu"]) for r in rows] == [
        (s, seed, imu) for s in ("synthetic:turn?duration=30", "synthetic:straight?duration=30")
        for seed in (0, 1, 2) for imu in ("paper-table2", "tactical")]
    for r in rows:
        assert r["status"] == "ok" and r["error"] == "" and r["wall_s"] > 0 and r["samples"] == 3000
        assert r["stats.samples"] == 3000 and r["stats.duration_s"] == pytest.approx(30.0)
    # the tactical grade (ADIS16495) is quieter than the paper's Table 2 IMU on every run pair
    for a, b in zip(rows[::2], rows[1::2], strict=True):
        assert b["stats.omega_err_x_sd"] < a["stats.omega_err_x_sd"]
    # CSV holds the same table; summary has each metric over each axis value
    csv_lines = (tmp_path / "c" / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 13 and csv_lines[0].startswith('"run","key","source","seed","imu","status","error","wall_s"')
    summ = pq.read_table(tmp_path / "c" / "summary.parquet").to_pylist()
    by = {(s["axis"], s["value"], s["metric"]): s for s in summ}
    sel = [r["stats.f_err_x_sd"] for r in rows if r["imu"] == "tactical"]
    s = by[("imu", "tactical", "stats.f_err_x_sd")]
    assert s["n"] == 6 and s["mean"] == pytest.approx(np.mean(sel), rel=1e-12)
    assert s["sd"] == pytest.approx(np.std(sel, ddof=1), rel=1e-12) and s["p50"] == pytest.approx(np.median(sel))
    assert by[("*", "*", "wall_s")]["n"] == 12
    page = (tmp_path / "c" / "index.html").read_text()
    # distributions over all runs and per value of each axis
    for h in ("all runs", "per source", "per seed", "per imu"):
        assert f"<h3>{h}</h3>" in page
    import xml.etree.ElementTree as ET

    svgs = [ET.fromstring(m.split("</svg>")[0] + "</svg>") for m in ("<svg" + x for x in page.split("<svg")[1:])]
    assert len(svgs) == 4 * 6  # (all, per source, per seed, per imu) x the six error SDs
    assert all(len([e for e in s.iter() if e.tag.endswith("rect")]) >= 1 for s in svgs)
    # a campaign that is complete: --resume runs nothing
    rc = main(["campaign", str(plan_path), "--out", str(tmp_path / "c"), "--scheduler", cluster[0].scheduler_address,
               "--resume"])
    assert rc == 0 and "12 of 12 runs recorded; running 0" in capsys.readouterr().err


def _npz_equal(a: Path, b: Path) -> None:
    with np.load(a) as x, np.load(b) as y:
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            assert x[k].dtype == y[k].dtype and x[k].tobytes() == y[k].tobytes(), k


def test_rows_equal_single_runs(cluster: Any, tmp_path: Path) -> None:
    rock = rocking_log(tmp_path / "rocking.bin", duration_s=40.0, gyro_bias=(0.01, 0.0, 0.0))
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text(f"""
[base]
imu_rate_hz = 100
duration_s = 30
gimbal = "off"  # the IMU on the airframe, as the log's own IMU (compare)
[matrix]
source = [{json.dumps(str(C310))}, "rocking.bin"]
seed = [0, 1, 2]
imu = ["paper-table2", "tactical"]
[run]
outputs = ["npz"]
metrics = ["stats", "allan", "compare", "validate"]
""")
    plan = load_plan(plan_path)
    assert len(plan.runs) == 12 and plan.runs[6].config["source"] == str(rock.resolve())
    res = run_campaign(plan, tmp_path / "c", _engine(cluster), quiet=True)
    assert not res.interrupted and res.executed == 12 and res.failed == 0
    rows = {r["key"]: r for r in _table(tmp_path / "c")}
    assert len(rows) == 12
    sources = {}
    for spec in plan.runs:
        row = rows[spec.key]
        # the single run, from the command line
        one = tmp_path / f"single{spec.index}"
        argv = [spec.config["source"], "--imu-rate", "100", "--duration", "30", "--gimbal", "off",
                "--seed", str(spec.axes["seed"]), "--imu", spec.axes["imu"], "--quiet", "--out", f"{one}.npz"]
        assert main(argv) == 0
        _npz_equal(tmp_path / "c" / row["output_npz"], Path(f"{one}.npz"))
        # its metrics, from the in-memory pipeline on the log parsed here (once per log)
        cfg = run_config(dict(spec.config))
        if cfg.source not in sources:
            src = make_run_source(cfg)
            imus = src.recorded_imus()
            sources[cfg.source] = (src, SimpleNamespace(spec=src.spec, recorded_imus=lambda v=imus: v, nav=src.nav),
                                   src.describe())
        src, seen, described = sources[cfg.source]
        ch = simulate(src, imu_rate_hz=100.0, duration_s=30.0, gimbal="off", seed=cfg.seed, imu=cfg.imu)
        expected, _ = compute_metrics(spec.metrics, ch, cfg, seen, described)
        got = {k: v for k, v in row.items() if k.startswith(("stats.", "allan.", "compare.", "validate."))}
        assert {k for k, v in got.items() if v is not None} == {k for k, v in expected.items() if v is not None}
        for k, v in expected.items():
            assert got[k] == v, (spec.index, k)
        # both logs carry the vehicle's own IMU: the sample tlog JSBSim's (SCALED_IMU), the rocking log IMU
        assert row["compare.imu"] == ("IMU[0]" if cfg.source.endswith(".bin") else "SCALED_IMU")
    # the rocking log's recorded gyro x carries the 0.01 rad/s bias the log writer put in
    # (run 7: seed 0 with the tactical IMU, whose own gyro bias instability, 0.8 deg/h = 4e-6 rad/s, is far below compare's
    # 2e-3 rad/s resolution on this log: 10 Hz attitude in 0.01 deg steps, see test_compare.py)
    r = rows[plan.runs[7].key]
    assert plan.runs[7].axes["imu"] == "tactical"
    assert r["compare.gyro_air_x_bias"] == pytest.approx(0.01, abs=2e-3)
    assert sorted(p.name for p in (tmp_path / "c" / "runs").iterdir()) == sorted(rows)  # no *.partial left


def test_killed_worker_is_retried(cluster: Any, tmp_path: Path) -> None:
    lc, client = cluster
    _settle(client)
    plan = plan_from_dict({"base": {"imu_rate_hz": 400.0}, "matrix": {"source": ["synthetic:turn?duration=1800"],
                                                                      "seed": [0, 1, 2, 3, 4, 5]},
                           "run": {"metrics": []}})
    th, out = _in_thread(lambda: run_campaign(plan, tmp_path / "c", _engine(cluster), quiet=True))
    pid, keys = _kill_when_processing(client, lambda k: k.startswith("agisim-run-"))
    th.join(timeout=600)
    assert "error" not in out, out
    _settle(client)
    res = out["result"]
    assert res.executed == 6 and res.failed == 0 and not res.interrupted
    by_key = {r["key"]: r for r in res.rows}
    for k in keys:  # the runs the dead worker held ran again, in another process
        row = by_key[k.split("-")[2]]
        assert row["status"] == "ok" and not row["worker"].endswith(f":{pid}")
    lines = (tmp_path / "c" / JOURNAL).read_text().splitlines()
    assert len(lines) == 6 and len({json.loads(x)["key"] for x in lines}) == 6  # nothing recorded twice


def test_a_run_whose_worker_keeps_dying_fails(cluster: Any, tmp_path: Path) -> None:
    lc, client = cluster
    _settle(client)
    plan = plan_from_dict({"base": {"imu_rate_hz": 400.0, "source": "synthetic:turn?duration=2400"},
                           "run": {"metrics": []}})
    th, out = _in_thread(lambda: run_campaign(plan, tmp_path / "c", _engine(cluster), quiet=True))
    pid, _ = _kill_when_processing(client, lambda k: k.startswith("agisim-run-"))
    _kill_when_processing(client, lambda k: k.startswith("agisim-run-"), not_pid=pid)  # allowed-failures = 1
    th.join(timeout=600)
    res = out["result"]
    assert res.failed == 1 and "worker running this run died" in res.rows[0]["error"]
    assert _table(tmp_path / "c")[0]["status"] == "failed"
    _settle(client)


def test_sigint_then_resume_runs_only_the_missing(cluster: Any, tmp_path: Path) -> None:
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text('[base]\nimu_rate_hz = 200\nsource = "synthetic:turn?duration=600"\n'
                         '[matrix]\nseed = {start = 0, stop = 10}\n[run]\nmetrics = []\n')
    out = tmp_path / "c"
    env = {**os.environ, "AGISIM_REPLAY_WORKERS": ""}
    proc = subprocess.Popen([sys.executable, "-m", "agisim_replay", "campaign", str(plan_path), "--out", str(out),
                             "--workers", "2", "--dashboard", "127.0.0.1:0"],
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        t_end = time.monotonic() + 300
        while time.monotonic() < t_end and proc.poll() is None:
            j = out / JOURNAL
            if j.exists() and len(j.read_text().splitlines()) >= 2:
                break
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    first = read_journal(out)
    n1 = len(first)
    assert 2 <= n1 < 10, err
    assert "campaign interrupted" in err and "--resume" in err
    if _has_bokeh():
        assert "dashboard http://127.0.0.1:" in err
    assert len(_table(out)) == n1  # the tables hold what finished
    res = run_campaign(load_plan(plan_path), out, _engine(cluster), resume=True, quiet=True)
    assert res.skipped == n1 and res.executed == 10 - n1 and res.failed == 0
    lines = [json.loads(x) for x in (out / JOURNAL).read_text().splitlines()]
    assert len(lines) == 10 and len({x["key"] for x in lines}) == 10  # each run once
    assert lines[:n1] == list(first.values())
    assert sorted(r["seed"] for r in _table(out)) == list(range(10))


def _has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def test_bad_sources_fail_their_rows_only(cluster: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "garbage.bin").write_bytes(os.urandom(3000))
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(C310.parent))
    http.server.SimpleHTTPRequestHandler.log_message = lambda *a: None  # type: ignore[method-assign]
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{srv.server_address[1]}/{C310.name}"
    try:
        plan_path = tmp_path / "plan.toml"
        plan_path.write_text(f'[base]\nimu_rate_hz = 50\nduration_s = 10\n[matrix]\nsource = ["synthetic:turn?duration=5", '
                             f'"missing.tlog", "garbage.bin", "{url}"]\n')
        rc = main(["campaign", str(plan_path), "--out", str(tmp_path / "c"), "--scheduler", cluster[0].scheduler_address,
                   "--quiet"])
    finally:
        srv.shutdown()
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and err.startswith("agisim-replay: error: 2 run(s) failed")
    rows = _table(tmp_path / "c")
    assert [r["status"] for r in rows] == ["ok", "failed", "failed", "ok"]
    assert "missing.tlog" in rows[1]["error"] and "\n" not in rows[1]["error"]
    assert rows[2]["error"] and "\n" not in rows[2]["error"] and rows[2]["stats.samples"] is None
    assert rows[3]["source"] == url and rows[3]["samples"] == 500
    import hashlib

    assert rows[3]["source_sha256"] == hashlib.sha256(C310.read_bytes()).hexdigest()


def test_validate_seeds_on_the_cluster(cluster: Any, capsys: pytest.CaptureFixture[str]) -> None:
    from agisim_replay.commands.validate import with_imu_errors
    from agisim_replay.validation import FilterConfig, GnssConfig, validate_chunk

    src = "synthetic:turn?duration=40"
    assert main(["validate", src, "--seeds", "3", "--json", "--scheduler", cluster[0].scheduler_address]) == 0
    res = json.loads(capsys.readouterr().out)
    assert main(["validate", src, "--seeds", "3", "--json", "--workers", "0"]) == 0
    assert json.loads(capsys.readouterr().out) == res
    # the seeds as the old validate made them: one error-free flight per case, re-seeded
    for case, gimbal in (("gimbal_off", "off"), ("gimbal_on", "sine")):
        flight = simulate(src, gimbal=gimbal, imu="none", imu_rate_hz=200.0)
        for i, s in enumerate((0, 1, 2)):
            run = validate_chunk(with_imu_errors(flight, "paper-table2", s), gnss=GnssConfig(), filt=FilterConfig(), seed=s)
            assert res[case]["rmse_per_seed"][i] == run.rmse


@pytest.mark.parametrize("plan, text", [
    ({"matrix": {"source": ["synthetic:turn"], "colour": [1]}}, "unknown axis 'colour'"),
    ({"base": {"source": "synthetic:turn"}, "run": {"metrics": ["speed"]}}, "unknown metric 'speed'"),
    ({"base": {"source": "synthetic:turn"}, "matrix": {"imu": ["paper-table2", "nope"]}}, "nope"),
    ({"base": {"source": "synthetic:turn", "out": "x.csv"}}, "[run] outputs"),
    ({"base": {"source": "synthetic:turn"}, "run": {"outputs": ["mavlink+udpout"]}}, "not a file output"),
    ({"matrix": {"source": ["logs/*.nothing"]}}, "matches no file"),
    ({"base": {"source": "synthetic:turn"}, "matrix": {"seed": [1, 1]}}, "same run twice"),
])
def test_plan_mistakes_stop_before_any_run(tmp_path: Path, capsys: pytest.CaptureFixture[str], plan: dict[str, Any],
                                           text: str) -> None:
    import tomllib  # noqa: F401 - the plan is written as TOML by hand below

    lines = []
    for table, body in plan.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in body.items()]
    (tmp_path / "p.toml").write_text("\n".join(lines) + "\n")
    rc = main(["campaign", str(tmp_path / "p.toml"), "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and text in err and err.count("\n") == 1, err
    assert not (tmp_path / "c").exists()


def test_existing_campaign_needs_resume_or_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "p.toml").write_text('[base]\nsource = "synthetic:static?duration=2"\nimu_rate_hz = 50\n')
    assert main(["campaign", str(tmp_path / "p.toml"), "--out", str(tmp_path / "c"), "--quiet"]) == 0  # in-process
    rc = main(["campaign", str(tmp_path / "p.toml"), "--out", str(tmp_path / "c")])
    assert rc == 2 and "--resume" in capsys.readouterr().err
    assert main(["campaign", str(tmp_path / "p.toml"), "--out", str(tmp_path / "c"), "--overwrite", "--quiet"]) == 0
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("mine")
    rc = main(["campaign", str(tmp_path / "p.toml"), "--out", str(tmp_path / "other"), "--overwrite"])
    assert rc == 2 and "not a campaign folder" in capsys.readouterr().err
    assert (tmp_path / "other" / "keep.txt").read_text() == "mine"


def test_journal_survives_a_cut_last_line(tmp_path: Path) -> None:
    with JournalWriter(tmp_path) as jw:
        jw.append({"key": "a", "status": "ok"})
        jw.append({"key": "b", "status": "failed"})
    with open(tmp_path / JOURNAL, "a") as fh:
        fh.write('{"key": "c", "sta')  # the machine died here
    assert list(read_journal(tmp_path)) == ["a", "b"]
    with JournalWriter(tmp_path) as jw:  # the cut line is dropped: run c is simply redone
        jw.append({"key": "d", "status": "ok"})
    assert list(read_journal(tmp_path)) == ["a", "b", "d"]
    text = (tmp_path / JOURNAL).read_text().replace('"key": "a"', '"key": "a"' + "}x", 1)
    (tmp_path / JOURNAL).write_text(text)
    with pytest.raises(InputError, match="line 1 is damaged"):
        read_journal(tmp_path)
