"""Stage modules: one per stage, each a Params dataclass, a pure function and a STAGE record."""

from __future__ import annotations

from vln3d.pipeline.dag import Pipeline
from vln3d.stages.consistency import NOTES
from vln3d.stages.input_checks import INPUT_CHECKS
from vln3d.viz.stage_views import VIEWS as STAGE_VIEWS

# The packages whose modules compute what these stages return: a stage's code digest counts every
# module of theirs its own module imports, transitively. Not the engine, store or CLI around them,
# not the pictures (viz: for inspect), not other stage modules (resolvers and dataset bindings).
# Stages only some built-in pipelines have, and the one to name (DagError says so when asked elsewhere)
ELSEWHERE = {"rgb_extract": "vln3d.stages:rgb_pipeline", "rgb_features": "vln3d.stages:rgb_pipeline",
             "evaluate_navigator": "vln3d.stages:paper_pipeline", "seg_images": "vln3d.stages:segmenter_pipeline",
             "train_segmenter": "vln3d.stages:segmenter_pipeline", "train_backbone": "vln3d.stages:segmenter_pipeline"}
CODE_ROOTS = ("vln3d.data", "vln3d.models", "vln3d.nav", "vln3d.formats", "vln3d.hashing", "vln3d.devices",
              "vln3d.distributed", "vln3d.checkpoint")
# what every built-in pipeline shares besides its stages (Pipeline's keyword arguments)
_HOUSE = {"code_roots": CODE_ROOTS, "input_checks": INPUT_CHECKS, "notes": NOTES, "elsewhere": ELSEWHERE,
          "views": STAGE_VIEWS}


def default_pipeline() -> Pipeline:
    """The pipeline `pipeline run` uses when the config names none: the Matterport3D stages
    over the dataset (a synthetic demo scan unless --data-root is given)."""
    from vln3d.stages import (
        cameras,
        encode,
        encode_instructions,
        pretrain,
        project,
        sample_queries,
        segment,
        train_navigator,
        voxelize,
    )
    from vln3d.stages.consistency import CHECKS, DERIVED, RUN_CHECKS
    from vln3d.stages.datasets import MATTERPORT

    stages = (cameras.STAGE, segment.STAGE, project.STAGE, voxelize.STAGE, sample_queries.STAGE, pretrain.STAGE,
              encode.STAGE, encode_instructions.STAGE, train_navigator.STAGE)
    return Pipeline(stages, MATTERPORT, checks=CHECKS, derived=DERIVED, run_checks=RUN_CHECKS, **_HOUSE)


def segmenter_pipeline() -> Pipeline:
    """Perception learned from the dataset itself (issue 31): ``cameras``, ``segment`` (the mesh
    oracle: the ground truth), ``seg_images`` (the decoded colour images), ``train_segmenter``
    (a SegFormer trained on the training scans' views, scored on the held-out ones) and
    ``train_backbone`` (a ResNet taught which classes a view shows: the RGB branch's backbone).
    `pipeline export segmenter --out DIR` then gives ``segment.model_dir`` of another run, and
    `pipeline export backbone --out FILE` its ``rgb_extract.weights``."""
    from vln3d.stages import cameras, seg_images, segment, train_backbone, train_segmenter
    from vln3d.stages.consistency import RUN_CHECKS
    from vln3d.stages.datasets import MATTERPORT

    stages = (cameras.STAGE, segment.STAGE, seg_images.STAGE, train_segmenter.STAGE, train_backbone.STAGE)
    return Pipeline(stages, MATTERPORT, run_checks=RUN_CHECKS, **_HOUSE)


def navigation_pipeline() -> Pipeline:
    """Instructions and the navigator only, over the scans of the R2R files (no images needed):
    the no-vision ablation on real R2R. ``--data-root`` holds r2r/ and connectivity/."""
    from vln3d.stages import encode_instructions, train_navigator
    from vln3d.stages.consistency import RUN_CHECKS
    from vln3d.stages.datasets import R2R_GRAPHS

    return Pipeline((encode_instructions.STAGE, train_navigator.BLIND_STAGE), R2R_GRAPHS, run_checks=RUN_CHECKS,
                    **_HOUSE)


def paper_pipeline() -> Pipeline:
    """The default pipeline plus ``evaluate_navigator``: the trained weights evaluated as a step of
    their own (other splits, the leaderboard's test split, 30 actions) without retraining
    (configs/paper.yaml); the instruction cache stored ragged (each instruction's own tokens:
    stage 1's ~1M instructions fit on a disk)."""
    from vln3d.stages import evaluate_navigator

    base = _ragged(default_pipeline())
    return Pipeline((*base.stages, evaluate_navigator.STAGE), base.dataset, checks=base.checks,
                    derived={**base.derived, **evaluate_navigator.DERIVED}, run_checks=base.run_checks,
                    **_HOUSE)


def paper_stage3_pipeline() -> Pipeline:
    """:func:`rgb_tsv_3d_pipeline` with the paper pipeline's ragged instruction cache, so stage 3
    and Table 2 at the paper's scale reuse stage 2's units (configs/paper-stage3.yaml,
    configs/paper-ablation.yaml)."""
    return _ragged(rgb_tsv_3d_pipeline())


def _ragged(base: Pipeline) -> Pipeline:
    """``base`` with encode_instructions storing its states ragged."""
    from vln3d.stages import encode_instructions

    stages = tuple(encode_instructions.RAGGED_STAGE if s.name == "encode_instructions" else s for s in base.stages)
    return Pipeline(stages, base.dataset, checks=base.checks, derived=base.derived, run_checks=base.run_checks,
                    **_HOUSE)


def rgb_pipeline() -> Pipeline:
    """The default pipeline plus the RGB branch's features, extracted from the colour images
    (``rgb_extract`` per viewpoint, ``rgb_features`` per scan), and ``evaluate_navigator``: the
    paper's Table 2 (``pipeline ablate``)."""
    from vln3d.stages import evaluate_navigator, rgb_extract, rgb_gather, train_navigator

    base = default_pipeline()
    stages = tuple(s for s in base.stages if s.name != "train_navigator")
    return Pipeline((*stages, rgb_extract.STAGE, rgb_gather.STAGE, train_navigator.RGB_STAGE,
                     evaluate_navigator.RGB_STAGE), base.dataset, checks=base.checks,
                    derived={**base.derived, **evaluate_navigator.DERIVED}, run_checks=base.run_checks,
                    **_HOUSE)


def rgb_tsv_pipeline() -> Pipeline:
    """Instructions, RGB features imported from an R2R feature TSV (``rgb_features.tsv``) and the
    navigator (``visual: rgb``), over the scans of the R2R files: the standard RGB agent on real R2R."""
    from vln3d.stages import encode_instructions, rgb_tsv, train_navigator
    from vln3d.stages.consistency import RUN_CHECKS
    from vln3d.stages.datasets import R2R_GRAPHS

    return Pipeline((encode_instructions.STAGE, rgb_tsv.STAGE, train_navigator.RGB_ONLY_STAGE), R2R_GRAPHS,
                    run_checks=RUN_CHECKS, **_HOUSE)


def rgb_tsv_3d_pipeline() -> Pipeline:
    """The default pipeline plus RGB features imported from an R2R feature TSV (``rgb_features``,
    e.g. the release's ResNet-152-places365.tsv, as in the paper) and the navigator over both:
    the paper's stage 3, 3D + RGB(*) (configs/paper-stage3.yaml)."""
    from vln3d.stages import evaluate_navigator, rgb_tsv, train_navigator

    base = default_pipeline()
    stages = tuple(s for s in base.stages if s.name != "train_navigator")
    return Pipeline((*stages, rgb_tsv.STAGE, train_navigator.RGB_STAGE, evaluate_navigator.RGB_STAGE), base.dataset,
                    checks=base.checks, derived={**base.derived, **evaluate_navigator.DERIVED},
                    run_checks=base.run_checks, **_HOUSE)
