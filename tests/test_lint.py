"""Style and types (DESIGN §8): ruff over the tree, mypy over the typed core, pipeline and campaign."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TYPED = ["agisim_replay/core", "agisim_replay/campaign", "agisim_replay/pipeline.py", "agisim_replay/plugins.py",
         "agisim_replay/records.py", "agisim_replay/cli.py", "agisim_replay/pacing.py", "agisim_replay/instances.py",
         "agisim_replay/sensing_config.py", "agisim_replay/tomlfile.py", "agisim_replay/units.py",
         "agisim_replay/progress.py", "agisim_replay/errors.py"]


def test_ruff_is_clean() -> None:
    pytest.importorskip("ruff", reason="ruff is in the test extra")
    out = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr


def test_mypy_on_the_core_is_clean() -> None:
    pytest.importorskip("mypy", reason="mypy is in the test extra")
    out = subprocess.run([sys.executable, "-m", "mypy", "--ignore-missing-imports", "--no-error-summary", *TYPED],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr


