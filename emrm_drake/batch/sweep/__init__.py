"""Monte-Carlo sweeps of scenarios on Dask's distributed scheduler (`emrm sweep`).

`grid.make_grid` expands the varied scenario fields (`--vary`) over the seeds and
validates every combination first; `run.run_sweep` runs each as one Dask task (a local
cluster by default, or `--scheduler`) and appends it to the resumable
`table.ResultsTable` (`DIR/results.csv`); `summary` summarises and plots it, `paired`
compares sweeps seed by seed. The table, resume, failure and summary rules:
docs/sweeps.md, "`emrm sweep`".
"""

from emrm_drake.batch.sweep.grid import Grid, SweepError, make_grid, parse_seeds, parse_vary
from emrm_drake.batch.sweep.run import case_study_metrics, dask_client, execute, run_sweep

__all__ = ["Grid", "SweepError", "make_grid", "parse_seeds", "parse_vary",
           "case_study_metrics", "dask_client", "execute", "run_sweep"]
