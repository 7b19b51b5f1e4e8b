"""Headless simulation: scene setup from a scenario, closed-loop runs, metrics, plots.

- :mod:`app.sim.runner`      closed-loop runs of a scenario, with their log;
- :mod:`app.sim.metrics`     a run's metrics (``metrics.json``);
- :mod:`app.sim.plots`       a run's PNG figures;
- :mod:`app.sim.export`      a run's per-cycle export (CSV or Parquet);
- :mod:`app.sim.report`      ``report``: the paper's four cases in one Markdown report;
- :mod:`app.sim.sweep`       ``sweep``: the runs of a spec in parallel (Dask), their
  table and summary;
- :mod:`app.sim.sweep_spec`  a sweep's spec, read and checked, and each run's values;
- :mod:`app.sim.sweep_run`   one run of a sweep and when it fails.
"""
