"""An RGB backbone learned from the pipeline's own views (issue 31, item 2), at smoke scale: the
segmenter pipeline's ``train_backbone`` teaches a ResNet-18 which classes one synthetic scan's
views show, scores it on the other scan's, `pipeline export backbone` writes the checkpoint that
``rgb_extract.weights`` loads unchanged, and its view features travel through the R2R TSV
export and the unchanged TSV import."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vln3d.cli import main
from vln3d.models.seg_training import VOID
from vln3d.models.tagger import average_precision, presence, scores


def test_presence_counts_a_class_from_its_share_of_the_labelled_pixels() -> None:
    lab = np.full((1, 10, 10), 0, np.uint8)
    lab[0, 0, :5] = 3  # 5 % of the labelled pixels
    lab[0, 1, 0] = 7  # 1 %
    lab[0, 9, :] = VOID  # void pixels do not count
    got = presence(lab, 0.02)
    assert got.shape == (1, 150) and np.flatnonzero(got[0]).tolist() == [0, 3]
    assert np.flatnonzero(presence(lab, 0.01)[0]).tolist() == [0, 3, 7]
    assert presence(np.full((1, 4, 4), VOID, np.uint8), 0.01).sum() == 0  # nothing labelled: nothing present


def test_average_precision_by_hand() -> None:
    # ranking: pos, neg, pos, neg -> precisions at the positives 1/1 and 2/3
    assert average_precision(np.array([0.9, 0.8, 0.7, 0.1]), np.array([1, 0, 1, 0])) == pytest.approx((1 + 2 / 3) / 2)
    assert average_precision(np.array([0.1, 0.9]), np.array([1, 0])) == pytest.approx(0.5)
    truth = np.array([[1, 0, 1], [0, 0, 1], [1, 0, 1]], np.float32)  # class 1 never, class 2 always: not scored
    got = scores(np.array([[0.9, 0.2, 0.6], [0.4, 0.1, 0.6], [0.3, 0.7, 0.6]], np.float32), truth, ("a", "b", "c"))
    assert got["classes"] == 1 and got["per_class_ap"] == {"a": pytest.approx((1 + 2 / 3) / 2, abs=1e-4)}
    # F1 at 0.5: predicted (0,a) (0,c) (1,c) (2,b) (2,c); true 5 cells; 4 hits -> 2 * 4 / (5 + 5)
    assert got["f1"] == 0.8


def test_the_tagger_loop_keeps_every_tensor_on_the_models_device(tmp_path: Path) -> None:
    import torch
    from device_audit import DeviceAudit

    from vln3d.models.seg_training import Views, ade_names
    from vln3d.models.tagger import Tagger, evaluate, train

    rng = np.random.default_rng(0)
    views = Views(rng.integers(0, 255, (4, 32, 40, 3), dtype=np.uint8),
                  rng.integers(0, 6, (4, 32, 40)).astype(np.uint8))
    y = presence(views.labels, 0.01)
    with DeviceAudit() as audit:
        model = Tagger("resnet18").to(torch.device("cpu"))
        curve = train(model, views, y, 2, 2, 1e-3, 0.0, 0, tmp_path / "work", 1, size=24)
        model.eval()
        got = evaluate(model, views, y, 2, ade_names(), size=24)
    assert audit.problems == [], "\n".join(audit.problems)
    assert [c["step"] for c in curve] == [1, 2] and got["views"] == 4


def test_a_resumed_run_is_the_uninterrupted_one(tmp_path: Path) -> None:
    """Killed after step 2 of 3 (its checkpoint kept), the run resumes and ends with the same
    weights and scores as a run that was never stopped; eval_every 0 still scores the end."""
    import shutil

    from vln3d.stages.train_backbone import Params, train_backbone

    rng = np.random.default_rng(1)
    units = ["s0/a", "s0/b", "s1/c"]
    images = {u: {"rgb": rng.integers(0, 255, (2, 32, 40, 3), dtype=np.uint8)} for u in units}
    maps = {u: {"labels": rng.integers(0, 4, (2, 32, 40)).astype(np.uint8) * (1 + i)} for i, u in enumerate(units)}
    p = Params(steps=3, batch_size=2, eval_every=0, checkpoint_every=1, val_scans=("s1",), device="cpu",
               input_size=24)
    whole = train_backbone(images, maps, p, tmp_path / "whole")
    m = whole["metrics"]
    assert m["val_scans"] == ["s1"] and m["val_views"] == 2 and m["train_views"] == 4 and m["feature_dim"] == 512
    assert m["final"]["val"]["views"] == 2 and all("val_map" not in c for c in m["curve"])
    train_backbone(images, maps, Params(**{**p.__dict__, "steps": 2}), tmp_path / "cut")
    shutil.copytree(tmp_path / "cut", tmp_path / "resumed")
    resumed = train_backbone(images, maps, p, tmp_path / "resumed")
    assert resumed["weights"] == whole["weights"] and resumed["metrics"]["final"] == m["final"]


@pytest.mark.slow
def test_a_learned_backbone_exports_and_its_features_go_through_the_tsv_path(tmp_path: Path, capsys) -> None:
    from vln3d.models.resnet import load_backbone

    flags = ["--store", str(tmp_path / "store"), "--set", "dataset.synthetic.scans=2",
             "--set", "dataset.synthetic.width=48", "--set", "dataset.synthetic.height=40",
             "--set", "dataset.synthetic.episodes_per_scan=4", "--set", "segment.mcap=false"]
    seg = [*flags, "--manifests", str(tmp_path / "m"), "--pipeline", "vln3d.stages:segmenter_pipeline",
           "--set", "train_backbone.steps=3", "--set", "train_backbone.batch_size=4",
           "--set", "train_backbone.eval_every=2", "--set", "train_backbone.input_size=32",
           "--set", "train_backbone.val_scans=[synth000001]"]
    assert main(["run", "--quiet", "--stage", "train_backbone", *seg]) == 0, capsys.readouterr()
    capsys.readouterr()
    assert main(["inspect", "train_backbone@*", "--json", *seg]) == 0
    metrics = json.loads(capsys.readouterr().out)["outputs"]["metrics"]["content"]
    assert metrics["val_scans"] == ["synth000001"] and metrics["train_views"] > 0 and metrics["val_views"] > 0
    assert [c["step"] for c in metrics["curve"]] == [1, 2, 3] and "val_map" in metrics["curve"][1]
    assert metrics["final"]["val"]["views"] == metrics["val_views"] and metrics["input_size"] == 32
    png = tmp_path / "backbone.png"
    assert main(["inspect", "train_backbone@*", "--png", str(png), *seg]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    weights = tmp_path / "backbone.safetensors"
    assert main(["export", "backbone", "--out", str(weights), *seg]) == 0
    said = capsys.readouterr().out
    assert f"to {weights}" in said and "rgb_extract.weights=" in said and "rgb_extract.input_size=32" in said
    load_backbone("resnet18", weights)  # what rgb_extract does with rgb_extract.weights
    # the backbone in the unchanged RGB pipeline, its features exported as the R2R TSV and imported
    rgb = [*flags, "--manifests", str(tmp_path / "m-rgb"), "--pipeline", "vln3d.stages:rgb_pipeline",
           "--set", "rgb_extract.backbone=resnet18", "--set", f"rgb_extract.weights={weights}",
           "--set", "rgb_extract.view_width=40", "--set", "rgb_extract.view_height=30",
           "--set", "rgb_extract.input_size=32"]
    assert main(["run", "--quiet", "--stage", "rgb_features", *rgb]) == 0, capsys.readouterr()
    tsv = tmp_path / "learned.tsv"
    assert main(["export", "rgb", "--out", str(tsv), *rgb]) == 0
    capsys.readouterr()
    data = next((tmp_path / "store" / "datasets").glob("synthetic-*"))
    imp = ["--store", str(tmp_path / "store2"), "--manifests", str(tmp_path / "m2"),
           "--pipeline", "vln3d.stages:rgb_tsv_pipeline", "--set", f"dataset.connectivity_dir={data / 'connectivity'}",
           "--set", f"dataset.r2r_dir={data / 'r2r'}", "--set", f"rgb_features.tsv={tsv}",
           "--set", "rgb_features.dim=512", "--set", "rgb_features.image_w=40", "--set", "rgb_features.image_h=30"]
    assert main(["run", "--quiet", "--stage", "rgb_features", *imp]) == 0, capsys.readouterr()
    again = tmp_path / "again.tsv"
    assert main(["export", "rgb", "--out", str(again), *imp]) == 0
    assert again.read_bytes() == tsv.read_bytes()
