"""``rgb_features`` (per scan) from ``rgb_extract``: a scan's viewpoints' view features in one
``features`` (N, 36, D) float32 array (row i = ``index["viewpoints"][i]``) and ``index``
(viewpoints, image_w, image_h, vfov); ``pipeline export rgb --out FILE.tsv`` writes the R2R
release format.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vln3d.pipeline import Array, Json, Partition, Stage


@dataclass(frozen=True)
class GatherParams:
    pass


def rgb_gather(features: Mapping[str, np.ndarray], view: Mapping[str, dict], p: GatherParams,
               partition: Partition) -> dict[str, object]:
    """A scan's viewpoints' ``rgb_extract`` features in one (N, 36, D) array, sorted by viewpoint."""
    ids = sorted(features)
    feats = np.stack([np.asarray(features[v], np.float32) for v in ids])
    return {"features": feats, "index": {"viewpoints": [v.split("/", 1)[1] for v in ids], **view[ids[0]]}}


STAGE = Stage(
    "rgb_features", rgb_gather, version="1", per="scan", params=GatherParams,
    inputs={"features": "rgb_extract.features", "view": "rgb_extract.view"},
    outputs={"features": Array(np.float32, ndim=3), "index": Json()},
)
