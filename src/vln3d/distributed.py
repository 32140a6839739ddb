"""Data-parallel training on one machine: ``world_size`` processes (ranks), each holding the
model and training on its share of every batch, gradients averaged by torch's
DistributedDataParallel (gloo on CPU, nccl on GPU).

A training stage with ``distributed.world_size > 1`` calls :func:`launch`, which forks the ranks
(memory-mapped inputs are shared, nothing is pickled), initialises the process group through a
file in the unit's work folder and returns rank 0's result; only rank 0 writes checkpoints,
logs and outputs. Batches are drawn exactly as in one process, then split (rank r takes items
r, r + world, ...), and each rank's loss is weighted by its share of the global count, so the
averaged gradient equals the one-process gradient of the whole batch (tested to float
tolerance for the navigator).
"""

from __future__ import annotations

import os
import pickle
import shutil
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from vln3d.runtime import note, recording

if TYPE_CHECKING:  # torch is imported where it is used: reading DistParams loads no compute
    import torch
    from torch import nn

T = TypeVar("T")


@dataclass(frozen=True)
class DistParams:
    world_size: int = 1  # ranks (processes); the batch size stays global
    backend: Literal["auto", "gloo", "nccl"] = "auto"  # auto: nccl when CUDA is available, else gloo


def rank_world() -> tuple[int, int]:
    """(rank, world size); (0, 1) outside a process group (and before torch is imported at all)."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def is_main() -> bool:
    return rank_world()[0] == 0


def shard(items: Sequence[T]) -> list[T]:
    """This rank's items of a batch: r, r + world, ..."""
    rank, world = rank_world()
    return list(items[rank::world])


def global_sum(x: float) -> float:
    """The sum of ``x`` over the ranks (``x`` itself in one process)."""
    if rank_world()[1] == 1:
        return float(x)
    import torch

    # NCCL reduces only GPU tensors: the rank's own GPU (launch set it), gloo the host
    nccl = torch.distributed.get_backend() == "nccl"
    dev = torch.device("cuda", torch.cuda.current_device()) if nccl else torch.device("cpu")
    t = torch.tensor([float(x)], dtype=torch.float64, device=dev)
    torch.distributed.all_reduce(t)
    return float(t[0])


def share_weighted(loss: torch.Tensor, count: int) -> tuple[torch.Tensor, float]:
    """A rank's mean ``loss`` over its ``count`` items, weighted by its share of all ranks' items
    so that DDP's averaged gradient is the gradient of the mean over every item; and that global
    mean's value. In one process: the loss itself and its value."""
    world = rank_world()[1]
    if world == 1:
        return loss, float(loss.detach())
    total = global_sum(count)
    return loss * (count * world / total), global_sum(float(loss.detach()) * count) / total


def wrap(model: nn.Module) -> Callable[[Callable[[], torch.Tensor]], torch.Tensor]:
    """``run(closure) -> loss``: through DistributedDataParallel in a process group (parameters
    broadcast from rank 0 now, gradients averaged in backward), else just ``closure()``."""
    if rank_world()[1] == 1:
        return lambda fn: fn()
    from torch import nn

    class _Closure(nn.Module):
        """DDP needs the step's computation to pass through a module's ``forward``; the training
        loops call their models' methods (rollouts, losses), so forward just runs the closure."""

        def __init__(self, model: nn.Module) -> None:
            super().__init__()
            self.model = model

        def forward(self, fn: Callable[[], torch.Tensor]) -> torch.Tensor:
            return fn()

    device = next(model.parameters()).device
    ids = [device] if device.type == "cuda" else None  # a rank's model on its own GPU (NCCL)
    return nn.parallel.DistributedDataParallel(_Closure(model), device_ids=ids, find_unused_parameters=True)


def launch(fn: Callable[..., T], p: DistParams, workdir: Path, *args: Any, device: str = "auto") -> T:
    """``fn(*args)`` on ``p.world_size`` forked ranks with a process group; rank 0's return value
    (and what it noted of how it ran, :mod:`vln3d.runtime`). One rank: a plain call. A rank that
    raises makes the launch raise (its message included). ``device`` is the stage's: on CUDA each
    rank gets a GPU of its own (rank r: GPU r mod the GPUs there) and the backend ``auto`` is NCCL."""
    if p.world_size < 1:
        raise ValueError(f"distributed.world_size must be at least 1, got {p.world_size}")
    if p.world_size == 1:
        return fn(*args)
    import torch
    import torch.multiprocessing

    cuda = torch.cuda.is_available() and (device == "auto" or device.startswith("cuda"))
    backend = p.backend if p.backend != "auto" else ("nccl" if cuda else "gloo")
    # Rank 0's result is pickled into a private folder of this launch (mode 0700, outside the
    # store), never into ``workdir``: a file planted in the store could otherwise run code when
    # it is unpickled here (issue 16). ``workdir`` stays the ranks' checkpoint folder.
    private = Path(tempfile.mkdtemp(prefix="vln3d-ddp-"))
    rendezvous, result = private / "rendezvous", private / "result"
    threads = max(1, torch.get_num_threads() // p.world_size)
    try:
        torch.multiprocessing.start_processes(_rank_main, args=(fn, args, p.world_size, backend, threads, rendezvous,
                                                                result),
                                              nprocs=p.world_size, start_method="fork")
        with open(result, "rb") as f:
            out, notes = pickle.load(f)  # written by our own rank 0 into the private folder
        note(**notes, distributed={"world_size": p.world_size, "backend": backend})
        return out
    finally:
        shutil.rmtree(private, ignore_errors=True)


def _rank_main(rank: int, fn, args, world: int, backend: str, threads: int, rendezvous: Path, result: Path) -> None:
    # a forked child must not reuse the parent's OpenMP thread pool (it would hang in the first
    # parallel op): the ranks run their ops on ``threads`` threads of their own
    import torch
    import torch.distributed

    torch.set_num_threads(threads)
    if backend == "nccl":
        torch.cuda.set_device(rank % torch.cuda.device_count())
    torch.distributed.init_process_group(backend, init_method=f"file://{rendezvous}", rank=rank, world_size=world)
    try:
        with recording() as notes:
            out = fn(*args)
        if rank == 0:
            tmp = result.with_name(result.name + ".tmp")
            with open(tmp, "wb") as f:
                pickle.dump((out, notes), f)
            os.replace(tmp, result)
    finally:
        torch.distributed.destroy_process_group()
