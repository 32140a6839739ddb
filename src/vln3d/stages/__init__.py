"""Stage modules: one per stage, each a Params dataclass, a pure function and a STAGE record."""

from __future__ import annotations

from vln3d.pipeline.dag import Pipeline


def default_pipeline() -> Pipeline:
    """The pipeline `pipeline run` uses when the config names none."""
    from vln3d.stages.engine_demo import engine_demo

    return engine_demo()
