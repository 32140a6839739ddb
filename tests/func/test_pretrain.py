"""pretrain on synthetic viewpoints: outputs, determinism, resume, and the paper's F_sem shape."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import new_engine
from vln3d.config import Config, RunOptions
from vln3d.data.synthetic.generate import SynthParams, generate
from vln3d.models import spconv_backend
from vln3d.models.encoder import EncoderConfig
from vln3d.models.pretraining import Batch, RegionQueryModel, train
from vln3d.models.region_query import HeadConfig
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import outputs, unit_record
from vln3d.stages import default_pipeline
from vln3d.store.codecs import load_artifact

TINY = {"steps": 6, "eval_every": 3, "checkpoint_every": 2, "batch_size": 2, "queries_per_viewpoint": 16,
        "encoder": {"widths": [8, 8, 8, 8, 8], "out_channels": 64}, "head": {"dim": 64, "heads": 4, "hidden": 32}}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("pre") / "mp"
    generate(root, SynthParams(scans=1, width=48, height=40, episodes_per_scan=2), progress=False)
    return root


def engine(tmp, data):
    return new_engine(tmp, sections={"pretrain": TINY}, pipeline=default_pipeline(), manifests=str(tmp / "m"),
                      data_root=data)


@pytest.fixture(scope="module")
def encoded(tmp_path_factory, data):
    eng = engine(tmp_path_factory.mktemp("enc"), data)
    assert run(eng, stages=["encode"], progress=False).ok
    return eng


@pytest.mark.slow  # a training loop: make test-slow
def test_pretrain_outputs_are_complete_and_deterministic(tmp_path, data, encoded):
    eng = encoded
    _, rec = unit_record(eng, "pretrain@*")
    metrics = outputs(eng, "pretrain@*")["metrics"]
    for name in ("train_paper", "val_paper", "train_matched", "val_matched"):
        assert 0.0 <= metrics["final"][name]["bacc"] <= 1.0 and metrics["final"][name]["n"] > 0
    assert [c["step"] for c in metrics["curve"]] == list(range(1, 7))
    assert metrics["train_viewpoints"] > metrics["val_viewpoints"] > 0
    if not torch.cuda.is_available():
        assert metrics["runtime"] == {"device": "cpu", "backend": "torch"}
    from safetensors.torch import load_file

    model = RegionQueryModel(EncoderConfig(widths=(8, 8, 8, 8, 8), out_channels=64), HeadConfig(dim=64, heads=4,
                                                                                                hidden=32))
    model.load_state_dict(load_file(load_artifact(eng.objects, rec["outputs"]["weights"])))
    assert list((eng.store_root / "logs").glob("pretrain@all-*/tensorboard/events.out.tfevents.*"))
    assert not (eng.store_root / "work").exists() or not list((eng.store_root / "work").iterdir())
    other = engine(tmp_path / "b", data)
    run(other, stages=["pretrain"], progress=False)
    _, rec2 = unit_record(other, "pretrain@*")
    assert rec2["outputs"]["weights"]["digest"] == rec["outputs"]["weights"]["digest"]  # bit-reproducible


def test_training_resumes_exactly(tmp_path):
    cfg_e, cfg_h = EncoderConfig(widths=(8, 8, 8), grid=(32, 32, 8), out_channels=16), HeadConfig(dim=16, heads=2,
                                                                                                   hidden=16)
    rng0 = np.random.default_rng(0)
    coords = np.unique(rng0.integers(0, [32, 32, 8], (300, 3)), axis=0).astype(np.int16)
    grid = {"coords": coords, "offsets": np.arange(len(coords) + 1, dtype=np.int32),
            "classes": rng0.integers(0, 150, len(coords)).astype(np.uint8),
            "counts": np.ones(len(coords), np.uint32), "shape": np.array([32, 32, 8], np.int16)}

    def draw(rng):
        q = np.column_stack([rng.integers(0, 16, (8, 3)), rng.integers(16, 32, (8, 3)), rng.integers(0, 150, 8)])
        q[:, 2], q[:, 5] = 0, 8
        return Batch([grid], [q.astype(np.int16)], [rng.integers(0, 2, 8).astype(np.uint8)])

    def fresh():
        torch.manual_seed(0)
        return RegionQueryModel(cfg_e, cfg_h)

    straight = fresh()
    (tmp_path / "a").mkdir()
    train(straight, draw, 6, 1e-3, 0.0, 0, tmp_path / "a", 2)
    resumed = fresh()
    (tmp_path / "b").mkdir()
    train(resumed, draw, 4, 1e-3, 0.0, 0, tmp_path / "b", 2)  # "killed" after step 4
    again = fresh()
    curve = train(again, draw, 6, 1e-3, 0.0, 0, tmp_path / "b", 2)  # a new process resumes
    assert [c["step"] for c in curve] == list(range(1, 7))
    for (k, a), (_, b) in zip(straight.state_dict().items(), again.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, atol=0, rtol=0, msg=k)


def test_encode_feature_store_and_hdf5_export(tmp_path, data, encoded):
    import h5py

    from vln3d.cli import main
    from vln3d.models.voxels import sparse_batch
    from vln3d.pipeline.read import FeatureStore

    eng = encoded
    scan = next(iter(eng.universe))
    fs = FeatureStore(eng.store_root, eng.manifests_root)
    assert fs.scans == [scan]
    vps = sorted(eng.universe[scan])
    assert sorted(vp for _, vp in fs.viewpoints()) == vps
    feat = fs.get(scan, vps[3])
    assert feat.shape == (16, 64) and feat.dtype == np.float16 and not feat.flags.writeable
    # the stored tokens are what the pretrained encoder gives for that viewpoint
    _, rec = unit_record(eng, "pretrain@*")
    from safetensors.torch import load_file

    model = RegionQueryModel(EncoderConfig(widths=(8, 8, 8, 8, 8), out_channels=64),
                             HeadConfig(dim=64, heads=4, hidden=32)).eval()
    model.load_state_dict(load_file(load_artifact(eng.objects, rec["outputs"]["weights"])))
    _, vrec = unit_record(eng, f"voxelize@{scan}/{vps[3]}")
    grid = {k: load_artifact(eng.objects, m) for k, m in vrec["outputs"].items()}
    c, f = sparse_batch([grid])
    with torch.no_grad():
        ref = model.encoder(torch.from_numpy(c), torch.from_numpy(f), 1).flatten(2).transpose(1, 2)[0]
    torch.testing.assert_close(torch.tensor(np.asarray(feat), dtype=torch.float32), ref, atol=2e-2, rtol=2e-3)
    out = tmp_path / "features.h5"
    assert main(["export", "features", "--out", str(out), "--store", str(eng.store_root), "--manifests",
                 str(eng.manifests_root), "--data-root", str(data)]) == 0
    with h5py.File(out) as h:
        assert len(h) == len(vps)
        np.testing.assert_array_equal(h[f"{scan}_{vps[3]}"][()], np.asarray(feat))
    with pytest.raises(Exception, match="no features"):
        fs.get(scan, "nope")
    from PIL import Image

    png = tmp_path / "encode.png"  # F_sem's token norms by direction (issue 30)
    assert main(["inspect", f"encode@{scan}", "--png", str(png), "--store", str(eng.store_root), "--manifests",
                 str(eng.manifests_root), "--data-root", str(data)]) == 0
    assert Image.open(png).size[0] > 600


@pytest.mark.skipif(not spconv_backend.available(), reason="needs spconv installed")
def test_encode_with_spconv_on_cpu_writes_the_same_features(tmp_path, data, encoded):
    """backend: spconv runs encode on CPU with one thread (the one setting where its CPU build is
    right) and stores what the pure-PyTorch backend stored; with two threads it is refused."""
    import shutil

    from vln3d.pipeline.read import FeatureStore

    store = tmp_path / "store"
    shutil.copytree(encoded.store_root, store)

    def eng(encode: dict) -> Engine:
        return Engine.from_config(Config(RunOptions(), {"pretrain": TINY, "encode": encode}, "t"),
                                  pipeline=default_pipeline(), store=str(store), manifests=str(tmp_path / "m"),
                                  data_root=str(data))

    spc = eng({"backend": "spconv", "threads": 1})
    assert run(spc, stages=["encode"], force=True, progress=False).ok
    scan = next(iter(encoded.universe))
    _, rec = unit_record(spc, f"encode@{scan}")
    assert rec["params"]["backend"] == "spconv" and "spconv" in rec["env"]  # the record says what computed it
    vps = sorted(encoded.universe[scan])
    ref = np.stack([np.asarray(FeatureStore(encoded.store_root, encoded.manifests_root).get(scan, v), np.float32)
                    for v in vps])
    new = np.stack([np.asarray(FeatureStore(store, tmp_path / "m").get(scan, v), np.float32) for v in vps])
    # the stage path; the layers' agreement is tested where their signal cannot fade
    # (tests/unit/test_spconv_backend.py): this tiny, briefly trained encoder's F_sem varies little
    np.testing.assert_allclose(new, ref, atol=2e-3, rtol=2e-3)
    rep = run(eng({"backend": "spconv", "threads": 2}), stages=["encode"], force=True, progress=False)
    assert not rep.ok and "encode.backend: backend 'spconv' refused" in str(rep.failures)
    rep = run(Engine.from_config(Config(RunOptions(), {"pretrain": {**TINY, "backend": "spconv", "device": "cpu"}},
                                        "t"), pipeline=default_pipeline(), store=str(store),
                                 manifests=str(tmp_path / "m"), data_root=str(data)),
              stages=["pretrain"], force=True, progress=False)
    assert not rep.ok and "pretrain.backend: backend 'spconv' refused" in str(rep.failures)
    assert "no backward" in str(rep.failures)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_pretrain_and_encode_on_cuda(tmp_path, data):
    """device: cuda (backend auto: spconv where installed) trains and encodes; the weights load on
    CPU and the records say which GPU ran them."""
    cfg = {"pretrain": {**TINY, "device": "cuda"}, "encode": {"device": "cuda"}}
    eng = Engine.from_config(Config(RunOptions(), cfg, "t"), pipeline=default_pipeline(),
                             store=str(tmp_path / "store"), manifests=str(tmp_path / "m"), data_root=str(data))
    assert run(eng, stages=["encode"], progress=False).ok
    _, rec = unit_record(eng, "pretrain@*")
    assert "cuda" in rec["env"]
    metrics = load_artifact(eng.objects, rec["outputs"]["metrics"])
    assert metrics["runtime"] == {"device": "cuda", "backend": "spconv" if spconv_backend.available() else "torch"}
    assert all(0.0 <= metrics["final"][k]["bacc"] <= 1.0 for k in ("train_paper", "val_matched"))
    from safetensors.torch import load_file

    model = RegionQueryModel(EncoderConfig(widths=(8, 8, 8, 8, 8), out_channels=64),
                             HeadConfig(dim=64, heads=4, hidden=32))
    model.load_state_dict(load_file(load_artifact(eng.objects, rec["outputs"]["weights"])))
