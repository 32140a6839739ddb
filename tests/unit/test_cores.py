"""Pool workers share the cores: each worker's numba kernels get cores // jobs threads."""

import os
import subprocess
import sys

PROBE = ("from vln3d.pipeline.cores import share_cores; share_cores(1); import numba; "
         "print(numba.config.NUMBA_NUM_THREADS, numba.get_num_threads())")


def _probe(code: str, **env: str) -> str:
    base = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    return subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_a_worker_gets_its_share_before_numba_loads():
    assert _probe(PROBE) == "1 1"


def test_the_users_numba_threads_are_kept():
    assert _probe(PROBE, NUMBA_NUM_THREADS="2") == "2 2"


def test_after_numba_loaded_the_share_is_set_at_run_time():
    code = ("import numba; from vln3d.pipeline.cores import share_cores; share_cores(1); "
            "print(numba.get_num_threads())")
    assert _probe(code) == "1"


def test_per_worker_divides_the_cores():
    from vln3d.pipeline.cores import per_worker

    n = os.cpu_count() or 1
    assert per_worker(1) == n and per_worker(n) == 1 and per_worker(4 * n) == 1
