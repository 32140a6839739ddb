"""The engine: stages, DAG, cache keys, planning, running and status. Knows nothing about voxels.

Public API::

    from vln3d.pipeline import Stage, Pipeline, Dataset, Array, Ragged, Json, Mcap, Blob
    engine = Engine.from_config(load_config("configs/default.yaml"))
    report = run(engine, stages=["voxelize"])
    rows = status(engine)
    grid = outputs(engine, "voxelize@<scan>/<viewpoint>")   # {output name: value}

The names are loaded when first asked for (PEP 562), so that importing one submodule
(``vln3d.pipeline.states``) does not import the whole engine: `pipeline --help` stays quick.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

# name -> the module that defines it
_EXPORTS = {
    **dict.fromkeys(("Array", "Blob", "Compressed", "Json", "Mcap", "McapLog", "Ragged", "RaggedValue", "Schema"),
                    "vln3d.formats"),
    **dict.fromkeys(("Dataset", "Pipeline", "load_pipeline"), "vln3d.pipeline.dag"),
    "Engine": "vln3d.pipeline.engine",
    **dict.fromkeys(("FeatureStore", "outputs"), "vln3d.pipeline.read"),
    **dict.fromkeys(("RunReport", "run"), "vln3d.pipeline.runner"),
    **dict.fromkeys(("Group", "Input", "Partition", "Source", "SourceContext", "Stage"), "vln3d.pipeline.stage"),
    "status": "vln3d.pipeline.status",
}

__all__ = [  # the keys of _EXPORTS (tests/unit/test_layering.py keeps them equal)
    "Array", "Blob", "Compressed", "Dataset", "Engine", "FeatureStore", "Group", "Input", "Json", "Mcap", "McapLog",
    "Partition", "Pipeline", "Ragged", "RaggedValue", "RunReport", "Schema", "Source", "SourceContext",
    "Stage", "load_pipeline", "outputs", "run", "status",
]


class _Package(types.ModuleType):
    """This package's module type: importing the submodule ``vln3d.pipeline.status`` would bind
    the package's ``status`` to that module; the exported function keeps the name, as it did when
    this package imported everything up front."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _EXPORTS and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'vln3d.pipeline' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # asked once
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


if TYPE_CHECKING:
    from vln3d.formats import Array, Blob, Compressed, Json, Mcap, McapLog, Ragged, RaggedValue, Schema
    from vln3d.pipeline.dag import Dataset, Pipeline, load_pipeline
    from vln3d.pipeline.engine import Engine
    from vln3d.pipeline.read import FeatureStore, outputs
    from vln3d.pipeline.runner import RunReport, run
    from vln3d.pipeline.stage import Group, Input, Partition, Source, SourceContext, Stage
    from vln3d.pipeline.status import status
