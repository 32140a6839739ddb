from dataclasses import dataclass

import numpy as np
import pytest

from vln3d.errors import DagError
from vln3d.pipeline import Array, Dataset, Input, Json, Pipeline, Stage
from vln3d.pipeline.dag import load_pipeline


@dataclass(frozen=True)
class P:
    pass


def f(p):
    return {}


def g(x, p):
    return {}


def ds(p, root):
    return {}


def mk(name, inputs=None, fn=g, outputs=None):
    return Stage(name, fn, version="1", per="viewpoint", params=P,
                 inputs=inputs or {}, outputs=outputs or {"x": Array(np.float32, ndim=1)})


def test_topological_order_is_stable():
    pipe = Pipeline((mk("c", {"x": "b.x"}), mk("a", fn=f), mk("b", {"x": "a.x"})), Dataset(ds, P))
    assert [s.name for s in pipe.order] == ["a", "b", "c"]
    assert pipe.ancestors(["c"]) == {"a", "b", "c"}
    assert pipe.descendants(["b"]) == {"b", "c"}


@pytest.mark.parametrize("stages, message", [
    (lambda: (mk("a", {"x": "nope.x"}),), "no stage named 'nope'"),
    (lambda: (mk("a", fn=f), mk("b", {"x": "a.y"})), "has no output 'y'"),
    (lambda: (mk("a", {"x": "b.x"}), mk("b", {"x": "a.x"})), "cycle"),
    (lambda: (mk("a", fn=f), mk("a", fn=f)), "two stages are named 'a'"),
    (lambda: (mk("a", fn=f), mk("b", {"x": Input("a.x", Array(np.int16, ndim=1))})), r"expects array\[int16"),
    (lambda: (mk("a", fn=f), mk("b", {"x": Input("a.x", Json())})), "expects json"),
])
def test_invalid_dags_are_clear_errors(stages, message):
    with pytest.raises(DagError, match=message):
        Pipeline(stages(), Dataset(ds, P))


def test_stage_declaration_errors():
    with pytest.raises(DagError, match="no argument"):
        mk("a", {"y": "b.x"}, fn=g)
    with pytest.raises(DagError, match="frozen dataclass"):
        Stage("a", f, version="1", per="viewpoint", params=dict, outputs={"x": Json()})
    with pytest.raises(DagError, match="per must be"):
        Stage("a", f, version="1", per="house", params=P, outputs={"x": Json()})
    with pytest.raises(DagError, match="lower_snake_case"):
        Stage("A b", f, version="1", per="scan", params=P, outputs={"x": Json()})
    with pytest.raises(DagError, match=r"stage\.output"):
        mk("a", {"x": "noDot"})


def test_load_pipeline_errors():
    with pytest.raises(DagError, match="module:attribute"):
        load_pipeline("engine_stages.PIPELINE")
    with pytest.raises(DagError, match="cannot load"):
        load_pipeline("engine_stages:NOPE")
    assert load_pipeline("engine_stages:PIPELINE").ref == "engine_stages:PIPELINE"


def test_dag_as_graphviz_and_mermaid_and_whole_first_paragraph_docs(capsys) -> None:
    from vln3d.cli import main

    assert main(["dag", "--dot"]) == 0
    dot = capsys.readouterr().out
    assert dot.startswith("digraph vln3d {") and '"voxelize" -> "sample_queries"' in dot and dot.rstrip().endswith("}")
    assert main(["dag", "--mermaid"]) == 0
    mermaid = capsys.readouterr().out
    assert mermaid.startswith("flowchart LR") and "voxelize -->|" in mermaid
    assert main(["dag", "--json"]) == 0
    import json

    docs = {r["stage"]: r["doc"] for r in json.loads(capsys.readouterr().out)}
    assert "``" not in "".join(docs.values()) and not docs["cameras"].endswith("world")  # not cut mid-phrase


def test_a_stage_of_another_builtin_pipeline_is_named_with_it() -> None:
    from vln3d.errors import DagError
    from vln3d.stages import default_pipeline

    with pytest.raises(DagError, match=r"'rgb_features' is not in this pipeline: it is a stage of --pipeline "
                                       r"vln3d\.stages:rgb_pipeline"):
        default_pipeline().stage("rgb_features")
    with pytest.raises(DagError, match="unknown stage 'nope'"):
        default_pipeline().stage("nope")
