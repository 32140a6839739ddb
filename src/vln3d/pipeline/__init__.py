"""The engine: stages, DAG, cache keys, planning, running and status. Knows nothing about voxels.

Public API::

    from vln3d.pipeline import Stage, Pipeline, Dataset, Array, Ragged, Json, Mcap, Blob
    engine = Engine.from_config(load_config("configs/default.yaml"))
    report = run(engine, stages=["voxelize"])
    rows = status(engine)
    grid = outputs(engine, "voxelize@<scan>/<viewpoint>")   # {output name: value}
"""

from vln3d.formats import Array, Blob, Compressed, Json, Mcap, McapLog, Ragged, RaggedValue, Schema
from vln3d.pipeline.dag import Dataset, Pipeline, load_pipeline
from vln3d.pipeline.engine import Engine
from vln3d.pipeline.read import FeatureStore, outputs
from vln3d.pipeline.runner import RunReport, run
from vln3d.pipeline.stage import Group, Input, Partition, Source, SourceContext, Stage
from vln3d.pipeline.status import status

__all__ = [
    "Array", "Blob", "Compressed", "Dataset", "Engine", "FeatureStore", "Group", "Input", "Json", "Mcap", "McapLog",
    "Partition", "Pipeline", "Ragged", "RaggedValue", "RunReport", "Schema", "Source", "SourceContext",
    "Stage", "load_pipeline", "outputs", "run", "status",
]
