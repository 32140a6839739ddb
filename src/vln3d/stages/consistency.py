"""Values several stages must share, checked when the engine is built: before anything runs.

The voxel grid and the class count are made by ``voxelize`` (its sizes and ``num_classes``); the
stages after it still carry their own copies of them (``pretrain.encoder.grid``, the class counts
of ``sample_queries`` and ``pretrain``), because removing those fields would change every
downstream cache key. A copy that disagrees with ``voxelize`` is a config error naming both keys,
found at plan time instead of after cameras -> voxelize have run.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from vln3d.errors import StageError


def grid_and_classes(params: Mapping[str, Any]) -> list[str]:
    """Problems with the grid and the class count the stages after ``voxelize`` assume."""
    vox = params.get("voxelize")
    if vox is None:
        return []
    try:
        grid = vox.shape
    except StageError as e:
        return [str(e)]
    n = vox.num_classes
    problems = []
    pre = params.get("pretrain")
    if pre is not None and tuple(pre.encoder.grid) != tuple(grid):
        problems.append(f"pretrain.encoder.grid is {list(pre.encoder.grid)}, but voxelize makes {list(grid)} cells "
                        "(voxelize.half_extent_* / voxelize.voxel_*)")
    copies = [("sample_queries.num_classes", getattr(params.get("sample_queries"), "num_classes", None))]
    if pre is not None:
        copies += [("pretrain.augmentation.num_classes", pre.augmentation.num_classes),
                   ("pretrain.encoder.in_channels", pre.encoder.in_channels),
                   ("pretrain.head.num_classes", pre.head.num_classes)]
    problems += [f"{key} is {value}, but voxelize.num_classes is {n} (every stage after voxelize counts its classes)"
                 for key, value in copies if value is not None and value != n]
    return problems


CHECKS = (grid_and_classes,)
