"""Whole-log analysis: per frame the model's and the driver's steering, mask summaries, stability.

`open_job(logs, model, compare, Settings(...))` opens the logs and models, and
`analyse(job, models, out)` (`run.run`) writes one Parquet table per log into `out`, resuming an interrupted run;
`pilotnet analyse` is the command line. Modules: `job` (settings and parts), `frames` (decoding and
preprocessing), `summary` (mask summaries), `compute` (one part), `table` (Parquet), `run` (the
local pipeline), `ray_runner` (the same parts on a Ray cluster).
"""

from __future__ import annotations

from pilotnet.analysis.job import Settings
from pilotnet.analysis.run import LogOutcome, open_job
from pilotnet.analysis.run import run as analyse
from pilotnet.analysis.table import read_metadata

__all__ = ["LogOutcome", "Settings", "analyse", "open_job", "read_metadata"]
