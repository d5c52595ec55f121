"""Campaigns: many runs (sources × seeds × IMUs × gimbals × …) on Dask, with a results table.

Data flow: ``plan`` (TOML -> RunSpecs with keys) -> ``engine`` (Dask client, one task per
run) -> ``task`` (on a worker: the single-run pipeline plus ``metrics``) -> ``journal``
(append-only, for --resume) -> ``results`` (Parquet/CSV, summary) and ``report``
(index.html). ``folder.run_campaign`` ties them together; docs/campaigns.md describes the
plan format, the engine options and the tables.
"""

from __future__ import annotations

from .engine import EngineOptions
from .folder import CampaignResult, run_campaign
from .plan import Plan, RunSpec, load_plan, plan_from_dict

__all__ = ["EngineOptions", "CampaignResult", "run_campaign", "Plan", "RunSpec", "load_plan", "plan_from_dict"]
