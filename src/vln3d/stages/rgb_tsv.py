"""``rgb_features`` (per scan) from an R2R feature TSV: the release files
(``ResNet-152-imagenet.tsv``) imported as they are, streaming and validated, each scan checked
against its connectivity graph. The same outputs as :mod:`vln3d.stages.rgb_gather`'s
(``pipeline export rgb --out FILE.tsv`` writes the release format back, bit for bit).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vln3d.errors import DataError, SourceError
from vln3d.pipeline import Array, Json, Partition, Source, SourceContext, Stage
from vln3d.stages.sources import graph_file


@dataclass(frozen=True)
class TsvParams:
    # the release file; its content is keyed as the source "tsv", its path is not
    tsv: str = field(default="", metadata={"key": False})
    dim: int = 2048
    image_w: int = 640  # what the index records (the TSV's own values are checked against them)
    image_h: int = 480
    vfov: int = 60


def _tsv(part: Partition, p: TsvParams, ctx: SourceContext) -> dict[str, Path]:
    path = Path(p.tsv)
    if not p.tsv or not path.is_file():
        raise SourceError(f"rgb_features.tsv {p.tsv!r} is not a file: give the R2R feature TSV "
                          "(e.g. ResNet-152-imagenet.tsv)")
    return {"features.tsv": path}


def rgb_import(tsv: Mapping[str, Path], graph: Mapping[str, Path], p: TsvParams,
               partition: Partition) -> dict[str, object]:
    """The scan's rows of the TSV, validated, every included viewpoint of its graph present."""
    from vln3d.data.connectivity import load_graph
    from vln3d.data.rgb_tsv import read_tsv

    (path,) = tsv.values()
    (gfile,) = graph.values()
    rows = sorted(read_tsv(path, p.dim, partition.scan), key=lambda r: r.viewpoint)
    for r in rows:
        if (r.image_w, r.image_h, r.vfov) != (p.image_w, p.image_h, p.vfov):
            raise DataError(f"{path}: {r.scan}/{r.viewpoint} has image_w, image_h, vfov "
                            f"{(r.image_w, r.image_h, r.vfov)}, config says {(p.image_w, p.image_h, p.vfov)}")
    have = {r.viewpoint for r in rows}
    missing = [v for v in load_graph(gfile.parent, partition.scan).included_ids if v not in have]
    if missing:
        raise DataError(f"{path}: scan {partition.scan} lacks {len(missing)} of its graph's viewpoints "
                        f"(first: {missing[0]})")
    feats = np.stack([r.features for r in rows]) if rows else np.zeros((0, 36, p.dim), np.float32)
    return {"features": feats, "index": {"viewpoints": [r.viewpoint for r in rows], "image_w": p.image_w,
                                         "image_h": p.image_h, "vfov": p.vfov}}


STAGE = Stage(
    "rgb_features", rgb_import, version="1", per="scan", params=TsvParams,
    sources={"tsv": Source(_tsv, "R2R view-feature TSV", shared=True),
             "graph": Source(graph_file, "connectivity graph")},
    outputs={"features": Array(np.float32, ndim=3), "index": Json()},
    code=("vln3d.data.rgb_tsv",),
)
