"""Session settings shared by every test."""

from __future__ import annotations

import os

# Commands that run on the Dask engine (validate, campaign) use one worker thread in the test
# process unless a test asks for worker processes (--workers N, --scheduler ADDR): a local
# cluster of processes per call would cost seconds of start-up each. tests/campaign/ runs real
# worker processes.
os.environ.setdefault("AGISIM_REPLAY_WORKERS", "0")
