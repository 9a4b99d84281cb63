"""What-if sweeps: many model-driven replays of one recording under changed signal programs,
demand, driver models and AV shares, each followed by the conflict analysis of its simulated
tracks; run on Dask (or in this process), rows streamed to ``sweep_runs.parquet``, summarised
with confidence intervals per factor level (``docs/sweep.md``).

:mod:`.spec` reads and checks ``SWEEP.toml``; :mod:`.signals`, :mod:`.demand`, :mod:`.vtypes`
make each level's inputs; :mod:`.run` executes one run; :mod:`.runner` schedules them (retry,
streaming, resume); :mod:`.report` aggregates.
"""
