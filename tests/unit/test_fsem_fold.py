"""F_sem fold (issue 31, item 3; configs/fold.yaml): the 1 m stage folded space-to-depth into
F_sem's last channels, F_sem's shape kept, the box head reading it back from F_sem alone, and the
paper's F_sem (no fold) unchanged in its parameters, records and keys."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grids import grid
from vln3d.models.configs import EncoderConfig, HeadConfig
from vln3d.models.encoder import SemanticEncoder
from vln3d.models.pretraining import RegionQueryModel
from vln3d.pipeline.keys import params_digest
from vln3d.stages.pretrain import Params

FOLD = EncoderConfig(widths=(8, 8, 8, 8, 8), out_channels=2048, fold_stage=2, fold_channels=16)


def test_each_token_holds_the_cells_under_it() -> None:
    enc = SemanticEncoder(FOLD)
    assert enc.fold_cells() == (4, 4, 4) and enc.fold_width() == 1024 and enc.head.out_channels == 1024
    stage = torch.randn(2, 8, 16, 16, 4)
    folded = enc._fold(stage)
    assert folded.shape == (2, 1024, 4, 4)
    projected = enc.fold(stage)
    # token (i, j) carries the 4 x 4 x 4 cells x in [4i, 4i + 4), y in [4j, 4j + 4), every z
    for i, j in ((0, 0), (1, 2), (3, 3)):
        np.testing.assert_allclose(folded[1, :, i, j].reshape(16, 4, 4, 4).detach().numpy(),
                                   projected[1, :, 4 * i:4 * i + 4, 4 * j:4 * j + 4].detach().numpy(), rtol=0, atol=0)
    f_sem = torch.cat([torch.zeros(2, 1024, 4, 4), folded], 1)
    torch.testing.assert_close(enc.unfold(f_sem), projected, rtol=0, atol=0)


def test_f_sem_keeps_its_shape_and_the_box_head_answers_from_it_alone() -> None:
    torch.manual_seed(0)
    model = RegionQueryModel(FOLD, HeadConfig(kind="box", dim=2048, decode_width=8, hidden=8))
    assert model.skip_stage == -1 and model.fold
    g = grid(1)
    f_sem = model.f_sem([g])
    assert f_sem.shape == (1, 2048, 4, 4)
    q = torch.tensor([[[0, 0, 0, 32, 32, 8, int(g["classes"][0])]]])
    maps = model.answer(f_sem, q)[1]
    # the map moves with F_sem's folded channels: they are read, not ignored
    bumped = f_sem.clone()
    bumped[:, 1024:] += 1.0
    assert not torch.allclose(model.answer(bumped, q)[1], maps)
    labels = torch.ones(1, 1, dtype=torch.long)
    model.loss([g], q, labels, torch.ones_like(labels, dtype=torch.bool), dense_weight=1.0).backward()
    assert model.encoder.fold.weight.grad.abs().sum() > 0 and model.head.unfold_map[0].weight.grad.abs().sum() > 0


def test_a_fold_needs_a_stage_that_fits() -> None:
    with pytest.raises(ValueError, match=r"encoder\.fold_stage 9"):
        SemanticEncoder(EncoderConfig(widths=(8,) * 5, fold_stage=9, fold_channels=4))
    with pytest.raises(ValueError, match="leave some to the deep projection"):
        SemanticEncoder(EncoderConfig(widths=(8,) * 5, out_channels=64, fold_stage=2, fold_channels=1))
    with pytest.raises(ValueError, match=r"encoder.fold_stage 1 is \(32, 32, 8\), not the box head's map"):
        RegionQueryModel(EncoderConfig(widths=(8,) * 5, fold_stage=1, fold_channels=1), HeadConfig(kind="box"))


def test_the_papers_f_sem_is_as_it_was() -> None:
    """No fold: the same parameters, the same record for encode, the same pretrain key."""
    enc = SemanticEncoder(EncoderConfig(widths=(8,) * 5))
    assert not hasattr(enc, "fold") and enc.head.out_channels == 2048
    assert set(EncoderConfig().record()) == {"in_channels", "widths", "out_channels", "grid", "out_xy"}
    assert {"fold_stage", "fold_channels"} <= set(FOLD.record())
    # keyed only when set: the demo's pretrain key is the one its committed manifest recorded
    # before the fields existed (manifests/pretrain, the default params)
    import json
    from pathlib import Path

    from vln3d.pipeline.keys import keyed_params

    lock = Path(__file__).resolve().parents[2] / "manifests" / "pretrain" / "_all.lock.json"
    assert set(json.loads(lock.read_text())["params"]) == {params_digest(Params(), "pretrain")}
    assert "fold_stage" not in keyed_params(Params(), "pretrain")["encoder"]
    assert params_digest(Params(), "pretrain") != params_digest(Params(encoder=EncoderConfig(
        widths=(16, 32, 64, 64, 128), fold_stage=2, fold_channels=4)), "pretrain")

