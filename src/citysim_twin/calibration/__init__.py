"""Car-following calibration from observed leader–follower pairs (IDM, EIDM, Krauss).

pairs → models/surrogate/simulate → objective → fit (DE per pair) → aggregate (class, global,
bootstrap, validation) → outputs; executors run the per-pair fits on a local spawn pool or Dask.
"""
