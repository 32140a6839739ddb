"""Stage modules: one per stage, each a Params dataclass, a pure function and a STAGE record."""

from __future__ import annotations

from vln3d.pipeline.dag import Pipeline


def default_pipeline() -> Pipeline:
    """The pipeline `pipeline run` uses when the config names none: the Matterport3D stages
    over the dataset (a synthetic demo scan unless --data-root is given)."""
    from vln3d.data.dataset import MATTERPORT
    from vln3d.stages import cameras, encode, pretrain, project, sample_queries, segment, voxelize

    stages = (cameras.STAGE, segment.STAGE, project.STAGE, voxelize.STAGE, sample_queries.STAGE, pretrain.STAGE,
              encode.STAGE)
    return Pipeline(stages, MATTERPORT)
