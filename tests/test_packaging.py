"""The built wheel installs agisim_replay.adapters and agisim_replay.schemas (never top level)."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_installs_adapters_and_schemas_in_a_fresh_venv(tmp_path: Path) -> None:
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(ROOT)],
                   check=True, timeout=300, cwd=tmp_path)
    wheel = next(dist.glob("agisim_replay-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert any(n.startswith("agisim_replay/adapters/sinks/") for n in names)
    assert any(n.startswith("agisim_replay/schemas/") and n.endswith(".msg") for n in names)
    assert not any(n.startswith(("adapters/", "schemas/")) for n in names), "top-level adapters/schemas installed"

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True, timeout=300)
    # runtime dependencies (numpy, scipy, ...) come from this interpreter's site-packages
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    code = (
        "import agisim_replay, agisim_replay.adapters.sinks.null as n, agisim_replay.adapters.sources.synthetic;"
        "from importlib.resources import files;"
        "root = files('agisim_replay.schemas');"
        "msgs = [p for d in root.iterdir() if d.is_dir() for m in d.iterdir() if m.is_dir() for p in m.iterdir() if p.name.endswith('.msg')];"
        "assert msgs, 'no .msg schema installed';"
        "print(agisim_replay.__file__); print(msgs[0].read_text()[:40])"
    )
    out = subprocess.run([str(py), "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert str(venv) in out.stdout.splitlines()[0]  # imported from the wheel, not the work tree

    # compiled kernels are cached in the user cache folder, never inside the installed package
    # (a __pycache__ left in site-packages outlives pip uninstall and shadows the next install)
    cache = tmp_path / "kernel-cache"
    env = {**os.environ, "AGISIM_REPLAY_CACHE_DIR": str(cache)}
    run_kernel = ("import numpy as np; from agisim_replay.core.jit import sincos, cache_dir;"
                  "s, c = sincos(np.linspace(0, 1, 5)); assert abs(s[-1] - np.sin(1.0)) < 1e-15; print(cache_dir())")
    out = subprocess.run([str(py), "-c", run_kernel], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).parent == cache
    pkg = Path(site, "agisim_replay")
    assert not [p for p in pkg.rglob("*") if p.suffix in (".nbi", ".nbc")], "numba cache written into site-packages"
    assert list(cache.rglob("*.nbi")) and list(cache.rglob("*.nbc"))


def test_kernel_cache_folder_is_keyed_by_versions_and_overridable(tmp_path: Path, monkeypatch) -> None:
    import numba

    import agisim_replay
    from agisim_replay.core import jit

    monkeypatch.setenv(jit.CACHE_ENV, str(tmp_path))
    assert jit.cache_dir() == tmp_path / f"{agisim_replay.__version__}-numba-{numba.__version__}"
    monkeypatch.delenv(jit.CACHE_ENV)
    default = jit.cache_dir()
    assert ROOT not in default.parents and Path(agisim_replay.__file__).parent not in default.parents
