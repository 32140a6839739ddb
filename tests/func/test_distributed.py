"""Data-parallel training: two CPU ranks (gloo, forked) give the same loss curve and weights as
one process with the whole batch (vln3d.distributed)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from toy_nav import IDS, star_graph, tiny_agent

from vln3d.data.connectivity import NavGraph
from vln3d.data.r2r import Episode
from vln3d.distributed import DistParams, launch
from vln3d.nav.env import NavEnv
from vln3d.nav.rollout import Instructions, RLParams
from vln3d.nav.training import Agent, Schedule, pairs, train

pytestmark = pytest.mark.slow  # the slow training loops: `make test-slow` (CI runs it after `make test`)


def _toy():
    g, ids = star_graph(), IDS
    eps = [Episode(i + 1, "toy", path, 0.0, ("go",), 4.0) for i, path in
           enumerate([(ids[0], ids[1]), (ids[0], ids[2]), (ids[0], ids[3]), (ids[1], ids[0], ids[2])])]
    rng = np.random.default_rng(0)
    instr = Instructions({"toy": rng.normal(size=(4, 6, 32)).astype(np.float16)},
                         {"toy": np.array([6, 5, 4, 6], np.int16)},
                         {"toy": {"instr_ids": ["1_0", "2_0", "3_0", "4_0"]}})
    return g, eps, instr, tiny_agent(positions=False, language_dropout=0.0)  # no randomness


def _fit(agent: Agent, g: NavGraph, eps: list[Episode], instr: Instructions, work: Path) -> tuple[list, dict]:
    s = Schedule(iterations=6, batch_size=4, lr=3e-3, il_weight=1.0, rl=False, checkpoint_every=3, eval_every=0)
    curve = train(agent, NavEnv(lambda _: g, 4), pairs(eps), instr, {}, s, RLParams(), 0, work)
    return curve, {k: v.clone() for k, v in agent.state_dict().items()}


def test_two_ranks_match_one_process_with_the_whole_batch(tmp_path: Path) -> None:
    g, eps, instr, agent = _toy()
    twin = copy.deepcopy(agent)
    one, w1 = _fit(agent, g, eps, instr, tmp_path / "one")
    two, w2 = launch(_fit, DistParams(world_size=2), tmp_path / "two", twin, g, eps, instr, tmp_path / "two")
    assert [p["iteration"] for p in two] == list(range(1, 7))
    np.testing.assert_allclose([p["il"] for p in two], [p["il"] for p in one], atol=2e-4)
    assert one[-1]["il"] < one[0]["il"]
    for k in w1:
        torch.testing.assert_close(w2[k], w1[k], atol=1e-4, rtol=1e-3)  # float sums in another order, through Adam
    assert (tmp_path / "two" / "agent.safetensors").is_file()  # rank 0 checkpoints


class _Planted:
    """A pickle that, if ever loaded, creates the file ``path`` (stands for arbitrary code)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def test_the_launch_reads_nothing_back_from_its_workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Rank 0's result travels through a private folder (mode 0700) of the launch, not
    <store>/work/<key>/ (issue 16, item 5): what the parent unpickles cannot be planted in the
    store, and pickles planted there never run."""
    import pickle

    from vln3d import distributed

    work, marker = tmp_path / "work", tmp_path / "code-ran"
    work.mkdir()
    planted = [work / name for name in ("ddp-000000000000.result", "result", "ddp.result")]
    for p in planted:
        p.write_bytes(pickle.dumps(_Planted(marker)))
    read_from: list[Path] = []
    real_load = pickle.load

    def spy(f):
        read_from.append(Path(f.name))
        return real_load(f)

    monkeypatch.setattr(distributed.pickle, "load", spy)

    def square(x: int) -> int:
        import torch.distributed as dist

        return x * x + dist.get_rank()

    assert launch(square, DistParams(world_size=2), work, 3) == 9  # rank 0's value
    (src,) = read_from
    assert work not in src.parents and tmp_path not in src.parents
    assert not src.parent.exists()  # the private folder is gone after the launch
    assert not marker.exists() and sorted(work.iterdir()) == sorted(planted)


def test_a_failing_rank_fails_the_launch(tmp_path: Path) -> None:
    def boom() -> None:
        import torch.distributed as dist

        if dist.get_rank() == 1:
            raise ValueError("rank 1 broke")

    with pytest.raises(Exception, match="rank 1 broke"):
        launch(boom, DistParams(world_size=2), tmp_path)
    with pytest.raises(ValueError, match="world_size must be at least 1"):
        launch(boom, DistParams(world_size=0), tmp_path)


def test_train_navigator_with_two_ranks_through_the_engine(tmp_path: Path) -> None:
    from test_navigation_pipeline import TINY_NAV

    from realdata import real_data
    from vln3d.config import Config, RunOptions
    from vln3d.pipeline import Engine, run
    from vln3d.pipeline.read import outputs, unit_record
    from vln3d.stages import navigation_pipeline

    def engine(dist: dict, name: str) -> Engine:
        data = real_data()
        sections = {"dataset": {"connectivity_dir": str(data.connectivity),
                                "r2r_dir": str(data.r2r), "scans": ["8194nk5LbLH", "8WUmhLawc2A"]},
                    "train_navigator": {**TINY_NAV, "visual": "none", "eval_splits": ["val_unseen"],
                                        "model": {"hidden": 32, "heads": 2}, "distributed": dist}}
        return Engine.from_config(Config(RunOptions(), sections, "t"), pipeline=navigation_pipeline(),
                                  store=str(tmp_path / "store"), manifests=str(tmp_path / name))

    one, two = engine({}, "m1"), engine({"world_size": 2}, "m2")
    assert run(one, progress=False).ok
    rep = run(two, progress=False)
    assert rep.ok, rep.failures
    k1, k2 = (unit_record(e, "train_navigator@*")[1]["key"] for e in (one, two))
    assert k1 != k2  # world_size is keyed once it is set
    m = outputs(two, "train_navigator@*")["metrics"]
    assert [c["iteration"] for c in m["curve"]] == [1, 2, 3] and m["final"]["val_unseen"]["episodes"] == 45


def test_pretrain_with_two_ranks_follows_the_one_process_curve(tmp_path: Path) -> None:
    from test_navigation_pipeline import TINY_PRETRAIN

    from vln3d.config import Config, RunOptions
    from vln3d.data.synthetic.generate import SynthParams, generate
    from vln3d.pipeline import Engine, run
    from vln3d.pipeline.read import outputs
    from vln3d.stages import default_pipeline

    data = tmp_path / "mp"
    generate(data, SynthParams(scans=1, width=48, height=40, episodes_per_scan=2), progress=False)
    base = {**TINY_PRETRAIN, "steps": 4, "eval_every": 4, "checkpoint_every": 2, "batch_size": 4}

    def curve(dist: dict, name: str) -> list[float]:
        eng = Engine.from_config(Config(RunOptions(), {"pretrain": {**base, "distributed": dist}}, "t"),
                                 pipeline=default_pipeline(), store=str(tmp_path / "store"),
                                 manifests=str(tmp_path / name), data_root=str(data))
        rep = run(eng, stages=["pretrain"], progress=False)
        assert rep.ok, rep.failures
        m = outputs(eng, "pretrain@*")["metrics"]
        assert "val_paper" in m["final"] or "train_paper" in m["final"]
        return [c["loss"] for c in m["curve"]]

    one, two = curve({}, "m1"), curve({"world_size": 2}, "m2")
    assert len(two) == 4
    # same batches, split in two: equal up to the balanced weighting within each half
    np.testing.assert_allclose(two, one, rtol=0.05)


def _shares() -> list:
    from vln3d.distributed import global_sum, rank_world, shard

    mine = shard(list(range(5)))
    return [rank_world(), mine, global_sum(sum(1 << i for i in mine))]


def _gradient(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    from vln3d.distributed import shard, share_weighted, wrap

    torch.manual_seed(0)
    m = torch.nn.Linear(3, 1)
    idx = shard(list(range(len(x))))
    run = wrap(m)  # kept alive through backward: DDP's reducer belongs to it
    loss, _ = run(lambda: share_weighted(((m(x[idx])[:, 0] - y[idx]) ** 2).mean(), len(idx)))
    loss.backward()
    return m.weight.grad.clone()


def test_ranks_split_the_batch_and_average_to_the_whole_batch_gradient(tmp_path: Path) -> None:
    # five items: rank 0 takes 0, 2, 4 and rank 1 takes 1, 3 — together each item once
    assert launch(_shares, DistParams(world_size=2), tmp_path) == [(0, 2), [0, 2, 4], 0b11111]
    x, y = torch.arange(15.0).view(5, 3) / 10, torch.tensor([1.0, -2.0, 0.5, 3.0, -1.0])
    whole = _gradient(x, y)  # one process: the mean over all five
    # unequal shares (3 and 2 items): plain DDP would average two means; the weighting makes it exact
    torch.testing.assert_close(launch(_gradient, DistParams(world_size=2), tmp_path, x, y), whole)
