"""Batches of frames on a Dask cluster: ``tachyon2mi frames/*.dat -o out/ --workers N``
(a local cluster of N worker processes) or ``--scheduler ADDRESS`` (an existing one).

The scheduling, retries and worker restarts are Dask's (``dask.distributed``, the
optional extra ``pip install 'tachyon2mi[cluster]'``); this package only turns a batch
into one Dask task per frame (:mod:`.client`), renders a frame on a worker exactly as
the serial batch does (:mod:`.worker`) and shows the batch's progress (:mod:`.progress`).
Nothing here imports Dask until a batch is sent.
"""
from __future__ import annotations

INSTALL_HINT = "pip install 'tachyon2mi[cluster]'"


def run_batch(*args, **kwargs) -> int:
    """:func:`tachyon2mi.cluster.client.run_batch` (imported on first use)."""
    from .client import run_batch as run
    return run(*args, **kwargs)
