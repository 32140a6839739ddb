"""How many threads a worker's compiled kernels use, so ``--jobs N`` workers share the cores.

The exact ray caster (numba, ``parallel=True``) takes every core by default; N workers would run
N x cores threads. A pool worker gets ``cores // N`` numba threads (a Ray task its ``num_cpus``)
unless ``NUMBA_NUM_THREADS`` is set. The caster's bits do not depend on its thread count (each ray
is cast alone), and torch's threads are left to the stages' own ``threads`` params: their floats
may depend on the count, so the engine never changes it.
"""

from __future__ import annotations

import os
import sys


def share_cores(threads: int) -> None:
    """Give this worker process's numba kernels ``threads`` threads (at least 1), unless the user
    chose with ``NUMBA_NUM_THREADS``."""
    n = max(1, int(threads))
    if "NUMBA_NUM_THREADS" in os.environ and sys.modules.get("numba") is None:
        return  # the user's choice
    numba = sys.modules.get("numba")
    if numba is None:
        os.environ["NUMBA_NUM_THREADS"] = str(n)  # read when numba is first imported (a stage computing)
        return
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


def per_worker(jobs: int) -> int:
    """The cores of this machine shared among ``jobs`` workers (at least one each)."""
    return max(1, (os.cpu_count() or 1) // max(1, jobs))
