"""Regenerate the example pictures of README.md (one per kind of plot the tool draws).

    python docs/img/make_images.py [--shared ../shared/logs]

plot.png       agisim-replay plot of synthetic:turn with the point gimbal and Table 2 errors
validate_*.png agisim-replay validate jsbsim:c310-paper --seeds 1 --report (signals, errors)
allan.png      agisim-replay allan synthetic:static?duration=3600 --imu tactical --report
compare.png    agisim-replay compare on plane_sitl_ap443_soaring.bin (a shared log; skipped without it)
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from agisim_replay.cli import main

HERE = Path(__file__).resolve().parent
SHARED = Path(sys.argv[sys.argv.index("--shared") + 1]) if "--shared" in sys.argv else HERE.parents[2] / "shared" / "logs"


def sh(*argv: str) -> None:
    if main(list(argv)) != 0:
        raise SystemExit(f"failed: agisim-replay {' '.join(argv)}")


with tempfile.TemporaryDirectory() as tmp:
    t = Path(tmp)
    sh("synthetic:turn", "--gimbal", "point:32.0,52.04,0", "--out", str(t / "turn.npz"), "--quiet")
    sh("plot", str(t / "turn.npz"), "--out", str(HERE / "plot.png"), "--overwrite")
    sh("validate", "jsbsim:c310-paper", "--seeds", "1", "--report", str(t / "val"))
    shutil.copy(t / "val" / "imu_signals_gimbal_on.png", HERE / "validate_signals.png")
    shutil.copy(t / "val" / "errors_gimbal_on.png", HERE / "validate_errors.png")
    sh("allan", "synthetic:static?duration=3600", "--imu", "tactical", "--report", str(t / "allan"))
    shutil.copy(t / "allan" / "allan.png", HERE / "allan.png")
    log = SHARED / "plane_sitl_ap443_soaring.bin"
    if log.is_file():
        sh("compare", str(log), "--plot", str(t / "cmp.png"))
        shutil.copy(t / "cmp.png", HERE / "compare.png")
    else:
        print(f"{log} not found: compare.png not regenerated")
