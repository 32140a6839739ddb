"""Values several stages share, stated once: derived when the engine is built, checked before anything runs.

The voxel grid and the class count are ``voxelize``'s (its sizes and ``num_classes``). The stages
after it take them from there (:data:`DERIVED`): a config states them once, under ``voxelize``.
Their params keep the fields (``pretrain.encoder.grid``, the class counts of ``sample_queries``
and ``pretrain``), so a unit's key is what it was when every config wrote the copies out, and
caches made then stay valid. A config may still set a copy; one that disagrees with ``voxelize``
is a config error naming both keys (:func:`grid_and_classes`), found at plan time instead of
after cameras -> voxelize have run.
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


# Quantities that only make sense above a bound: (stage, field, lowest allowed, inclusive, what it is).
# A value outside is a config error naming its key, before anything runs (a negative tolerance would
# otherwise fail every camera, one by one).
BOUNDS = (
    ("cameras", "max_offset_m", 0.0, False, "the allowed gap between a .conf camera and its graph position, metres"),
)


def bounds(params: Mapping[str, Any]) -> list[str]:
    """Problems with values outside :data:`BOUNDS`."""
    problems = []
    for stage, name, low, inclusive, what in BOUNDS:
        value = getattr(params.get(stage), name, None)
        if value is None or isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if value != value or (value < low if inclusive else value <= low) or value == float("inf"):
            problems.append(f"{stage}.{name} is {value!r}: give a finite number {'>=' if inclusive else '>'} {low} "
                            f"({what})")
    return problems


def _grid(params: Mapping[str, Any]) -> tuple[int, int, int]:
    return params["voxelize"].shape


def _classes(params: Mapping[str, Any]) -> int:
    return params["voxelize"].num_classes


DERIVED = {
    "sample_queries.num_classes": _classes,
    "pretrain.augmentation.num_classes": _classes,
    "pretrain.encoder.in_channels": _classes,
    "pretrain.encoder.grid": _grid,
    "pretrain.head.num_classes": _classes,
}
def devices(params: Mapping[str, Any]) -> list[str]:
    """Each stage's ``device`` names one this machine has (torch is imported only when one names
    CUDA): a run's check, so that a missing GPU stops it before the stages before that one run."""
    problems = []
    for name, p in params.items():
        device = getattr(p, "device", None)
        if not isinstance(device, str) or device in ("auto", "cpu"):
            continue
        from vln3d.devices import resolve_device
        from vln3d.errors import ConfigError

        try:
            resolve_device(device, f"{name}.device")
        except ConfigError as e:
            problems.append(str(e))
    return problems


def oracle_perception(params: Mapping[str, Any], dataset: Any, data_root: Any) -> list[str]:
    """On real scans, a run whose segmenter is the mesh's ground truth says so: its results are an
    oracle's, not comparable with the paper's (a learned segmenter, §3.1)."""
    from vln3d.stages.datasets import resolve_source

    seg = params.get("segment")
    if seg is None or getattr(seg, "segmenter", "") != "mesh" or resolve_source(dataset, data_root) != "matterport":
        return []
    return ["perception is the ground-truth ORACLE (segment.segmenter: mesh, the house mesh's labels): these "
            "results are an upper bound, not comparable with the paper's learned segmenter "
            "(configs/matterport.yaml uses one: segment.segmenter: hf)"]


CHECKS = (grid_and_classes, bounds)
NOTES = (oracle_perception,)
RUN_CHECKS = (devices,)
