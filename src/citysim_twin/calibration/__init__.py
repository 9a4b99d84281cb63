"""Car-following calibration from observed leader–follower pairs (IDM, EIDM, Krauss).

pairs → models / surrogate / simulate → objective → fit (DE per pair, lock-step) → aggregate
(split, class and global medians, bootstrap) and joint (one set per class) → outputs;
executors run the per-pair fits on a local spawn pool or Dask; run ties it together.
"""
