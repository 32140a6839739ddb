"""A segmenter learned from the pipeline's own renders (issue 31, item 1), at smoke scale: the
segmenter pipeline trains a tiny SegFormer on one synthetic scan's views against the mesh labels,
scores it on the other scan's, and `pipeline export segmenter` writes a folder that
``segment.segmenter: hf`` loads and runs unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vln3d.cli import main
from vln3d.errors import Vln3dError
from vln3d.models.seg_training import VOID, confusion, iou_scores

TINY = ["--set", "train_segmenter.model.hidden_sizes=[8,16,24,32]", "--set", "train_segmenter.model.depths=[1,1,1,1]",
        "--set", "train_segmenter.model.num_attention_heads=[1,1,1,1]",
        "--set", "train_segmenter.model.decoder_hidden_size=16"]


def test_iou_is_counted_as_mmsegmentation_counts_it() -> None:
    truth = np.array([[0, 0, 1, 1], [2, 2, VOID, 1]], np.uint8)
    pred = np.array([[0, 1, 1, 1], [2, 0, 3, 1]], np.uint8)
    conf = confusion(truth, pred, num_classes=4)
    assert conf.sum() == 7  # the void pixel is not counted
    got = iou_scores(conf, ["a", "b", "c", "d"])
    # a: TP 1, FP 1 (the 2 predicted 0), FN 1 -> 1/3; b: TP 3, FP 1, FN 0 -> 3/4; c: TP 1, FN 1 -> 1/2
    assert got["per_class_iou"] == {"a": round(1 / 3, 4), "b": 0.75, "c": 0.5}  # d: empty union, left out
    assert got["miou"] == round((1 / 3 + 0.75 + 0.5) / 3, 4) and got["pixel_acc"] == round(5 / 7, 4)
    assert iou_scores(np.zeros((4, 4), np.int64), list("abcd"))["miou"] is None


@pytest.mark.slow
def test_a_segmenter_learned_on_one_scan_is_scored_on_the_other_and_loads_as_hf(tmp_path: Path, capsys,
                                                                                 monkeypatch) -> None:
    flags = ["--store", str(tmp_path / "store"), "--manifests", str(tmp_path / "m"),
             "--set", "dataset.synthetic.scans=2", "--set", "dataset.synthetic.width=48",
             "--set", "dataset.synthetic.height=40", "--set", "dataset.synthetic.episodes_per_scan=4"]
    seg = ["--pipeline", "vln3d.stages:segmenter_pipeline", *TINY, "--set", "train_segmenter.steps=4",
           "--set", "train_segmenter.batch_size=4", "--set", "train_segmenter.eval_every=2",
           "--set", "train_segmenter.checkpoint_every=2", "--set", "train_segmenter.val_scans=[synth000001]",
           "--set", "segment.mcap=false"]
    assert main(["run", "--quiet", "--stage", "train_segmenter", *flags, *seg]) == 0, capsys.readouterr()
    capsys.readouterr()
    assert main(["inspect", "train_segmenter@*", "--json", *flags, *seg]) == 0
    metrics = json.loads(capsys.readouterr().out)["outputs"]["metrics"]["content"]
    assert metrics["val_scans"] == ["synth000001"] and metrics["train_views"] > 0 and metrics["val_views"] > 0
    val = metrics["final"]["val"]
    assert 0.0 <= val["miou"] <= 1.0 and val["per_class_iou"] and 0 < val["pixels"] <= metrics["val_views"] * 48 * 40
    assert [c["step"] for c in metrics["curve"]] == [1, 2, 3, 4] and "val_miou" in metrics["curve"][1]
    png = tmp_path / "segmenter.png"
    assert main(["inspect", "train_segmenter@*", "--png", str(png), *flags, *seg]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    out = tmp_path / "segmenter"
    assert main(["export", "segmenter", "--out", str(out), *flags, *seg]) == 0
    said = capsys.readouterr().out
    assert f"to {out}" in said and "segment.model_dir=" in said
    assert {"config.json", "model.safetensors", "preprocessor_config.json"} <= {f.name for f in out.iterdir()}
    assert main(["export", "segmenter", "--out", str(out), *flags, *seg]) == 2  # never over a folder with files
    assert "not an empty folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()  # an empty --out is filled
    assert main(["export", "segmenter", "--out", str(empty), *flags, *seg]) == 0
    assert sorted(f.name for f in empty.iterdir()) == sorted(f.name for f in out.iterdir())
    capsys.readouterr()

    def half_written(config, weights, folder: Path) -> None:
        (folder / "config.json").write_text("{}")
        raise Vln3dError("the disk is full")

    monkeypatch.setattr("vln3d.models.seg_training.export_pretrained", half_written)
    broken = tmp_path / "broken"
    assert main(["export", "segmenter", "--out", str(broken), *flags, *seg]) == 2
    assert "the disk is full" in capsys.readouterr().err
    assert not broken.exists() and not [f for f in tmp_path.iterdir() if f.name.startswith(".broken")]
    monkeypatch.undo()
    # the exported folder through the unchanged hf path of the default pipeline's segment
    hf = ["--set", "segment.segmenter=hf", "--set", f"segment.model_dir={out}", "--set", "segment.mcap=false"]
    learned = [*flags[:2], "--manifests", str(tmp_path / "m-hf"), *flags[4:]]
    assert main(["run", "--quiet", "--stage", "segment", "--scan", "synth000001", *learned, *hf]) == 0
    capsys.readouterr()
    assert main(["inspect", "segment@synth000001", "--json", *learned, *hf]) == 0
    units = json.loads(capsys.readouterr().out)
    assert len(units) == metrics["val_viewpoints"] and all(u["state"] == "FRESH" for u in units), units


def test_the_segmenter_loop_keeps_every_tensor_on_the_models_device(tmp_path: Path) -> None:
    """Training, prediction and scoring under the device audit (tests/helpers/device_audit.py):
    the model on a ``torch.device``, the pixels and labels made there, no host/device mix."""
    import torch
    from device_audit import DeviceAudit

    from vln3d.models.seg_training import SegformerSize, Views, ade_names, build_model, evaluate, train

    rng = np.random.default_rng(0)
    views = Views(rng.integers(0, 255, (4, 32, 40, 3), dtype=np.uint8),
                  rng.integers(0, 150, (4, 32, 40)).astype(np.uint8))
    size = SegformerSize(hidden_sizes=(8, 16, 24, 32), depths=(1, 1, 1, 1), num_attention_heads=(1, 1, 1, 1),
                         decoder_hidden_size=16)
    with DeviceAudit() as audit:
        model = build_model(size, ade_names()).to(torch.device("cpu"))
        curve = train(model, views, 2, 2, 1e-3, 0.0, 0, tmp_path / "work", 1)
        model.eval()
        scores = evaluate(model, views, 2, ade_names())
    assert audit.problems == [], "\n".join(audit.problems)
    assert [c["step"] for c in curve] == [1, 2] and scores["pixels"] == 4 * 32 * 40


def test_without_evaluations_on_the_way_the_end_is_still_scored(tmp_path: Path) -> None:
    """``eval_every: 0`` (or a run resumed past its last step): the final scores are computed once
    at the end, and a rerun from the complete checkpoint gives the same."""
    from vln3d.models.seg_training import SegformerSize
    from vln3d.stages.train_segmenter import Params, train_segmenter

    rng = np.random.default_rng(1)
    units = ["s0/a", "s0/b", "s1/c"]
    images = {u: {"rgb": rng.integers(0, 255, (2, 32, 40, 3), dtype=np.uint8)} for u in units}
    maps = {u: {"labels": rng.integers(0, 4, (2, 32, 40)).astype(np.uint8)} for u in units}
    p = Params(steps=2, batch_size=2, eval_every=0, checkpoint_every=1, val_scans=("s1",), device="cpu",
               model=SegformerSize(hidden_sizes=(8, 16, 24, 32), depths=(1, 1, 1, 1),
                                   num_attention_heads=(1, 1, 1, 1), decoder_hidden_size=16))
    first = train_segmenter(images, maps, p, tmp_path / "work")
    m = first["metrics"]
    assert m["val_scans"] == ["s1"] and m["val_views"] == 2 and m["train_views"] == 4
    assert m["final"]["val"]["pixels"] == 2 * 32 * 40 and all("val_miou" not in c for c in m["curve"])
    again = train_segmenter(images, maps, p, tmp_path / "work")  # resumes at step 2: trains nothing
    assert again["metrics"]["final"] == m["final"] and again["weights"] == first["weights"]


def test_seg_images_decodes_the_same_pixels_without_simd(tmp_path: Path) -> None:
    """seg_images is declared portable: libjpeg-turbo's accurate integer IDCT gives the same pixels
    with its SIMD paths off (JSIMD_FORCENONE, as `make smoke` forces for the other stages)."""
    import hashlib
    import os
    import subprocess
    import sys

    from PIL import Image

    rng = np.random.default_rng(0)
    smooth = np.cumsum(rng.integers(-3, 4, (128, 160, 3)), axis=1) % 256
    path = tmp_path / "view.jpg"
    Image.fromarray(smooth.astype(np.uint8)).save(path, quality=90)
    probe = ("import hashlib, sys; from vln3d.data.images import read_color; "
             "print(hashlib.sha256(read_color(sys.argv[1]).tobytes()).hexdigest())")
    got = {}
    for name, extra in (("simd", {}), ("none", {"JSIMD_FORCENONE": "1"})):
        env = {**os.environ, **extra}
        got[name] = subprocess.run([sys.executable, "-c", probe, str(path)], env=env, capture_output=True,
                                   text=True, check=True).stdout.strip()
    from vln3d.data.images import read_color

    assert got["simd"] == got["none"] == hashlib.sha256(read_color(path).tobytes()).hexdigest()
