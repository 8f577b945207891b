"""Whole libraries: clips found by path, folder or glob, run in parallel on dask.distributed (a local
cluster of processes, or an existing cluster), resumable, one result file per clip."""
