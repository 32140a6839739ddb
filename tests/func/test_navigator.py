"""Language split at the last layer, the navigator learning a toy task, A2C returns, resume."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from toy_nav import IDS, star_graph, tiny_agent

from vln3d.data.r2r import Episode
from vln3d.errors import SourceError
from vln3d.nav import language
from vln3d.nav.env import NavEnv
from vln3d.nav.rollout import Instructions, RLParams, _a2c, rollout
from vln3d.nav.training import Schedule, evaluate_splits, pairs, train


def test_minilm_last_layer_on_cached_states_equals_the_full_model(tmp_path: Path) -> None:
    from safetensors.torch import save_file

    tok, bert = language.load(language.model_dir(""))
    texts = ["Walk past the sofa and stop at the door.", "Turn left."]
    states, lengths = language.frozen_states(tok, bert, texts, 32)
    assert states.dtype == np.float16 and states.shape == (2, 32, 384) and list(lengths) == [12, 5]
    layer = language.LastLayer.of(bert)
    tokens, sentence = layer(torch.from_numpy(states), torch.from_numpy(lengths).long())
    full = bert(**tok(texts, padding="max_length", max_length=32, return_tensors="pt")).last_hidden_state
    for i, n in enumerate(lengths):
        torch.testing.assert_close(tokens[i, :n], full[i, :n], atol=2e-2, rtol=0)
    torch.testing.assert_close(sentence, tokens[:, 0])
    # rebuilt from the saved config + weights, as train_navigator does
    save_file(bert.encoder.layer[-1].state_dict(), tmp_path / "last.safetensors")
    from vln3d.stages.encode_instructions import _config_json

    again = language.LastLayer.saved(_config_json(bert.config), tmp_path / "last.safetensors").eval()
    torch.testing.assert_close(again(torch.from_numpy(states), torch.from_numpy(lengths).long())[0], tokens)


def test_a_missing_model_folder_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match=f"{tmp_path / 'nope'} has no config.json"):
        language.model_dir(str(tmp_path / "nope"))


def _toy(tmp_path: Path, positions: bool = False, same_text: bool = False):
    """A star graph: two instructions, 'east' and 'north', each of its own random states
    (``same_text``: one text for both, so that only what the agent sees tells them apart)."""
    g, ids = star_graph(), IDS
    eps = [Episode(1, "toy", (ids[0], ids[2]), 0.0, ("east",), 4.0),
           Episode(2, "toy", (ids[0], ids[1]), 0.0, ("north",), 4.0)]
    rng = np.random.default_rng(0)
    states = {"toy": rng.normal(size=(2, 6, 32)).astype(np.float16)}
    if same_text:
        states["toy"][1] = states["toy"][0]
    instr = Instructions(states, {"toy": np.array([6, 6], np.int16)}, {"toy": {"instr_ids": ["1_0", "2_0"]}})
    return g, eps, instr, tiny_agent(positions)


def test_the_navigator_learns_a_toy_task_with_il_and_a2c(tmp_path: Path) -> None:
    g, eps, instr, agent = _toy(tmp_path)
    env = NavEnv(lambda s: g, max_steps=4)
    before, _ = evaluate_splits(agent, env, {"toy": eps}, instr, {})
    s = Schedule(iterations=60, batch_size=2, lr=3e-3, il_weight=1.0, rl=True, checkpoint_every=20, eval_every=0)
    curve = train(agent, env, pairs(eps), instr, {}, s, RLParams(), 0, tmp_path)
    after, trajs = evaluate_splits(agent, env, {"toy": eps}, instr, {})
    assert before["toy"]["sr"] < 1.0
    assert after["toy"]["sr"] == 1.0 and after["toy"]["spl"] == pytest.approx(1.0)
    assert curve[-1]["il"] < curve[0]["il"]
    assert {t["instr_id"] for t in trajs["toy"]} == {"1_0", "2_0"}


def test_training_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    s = Schedule(iterations=6, batch_size=2, lr=1e-3, rl=True, checkpoint_every=3, eval_every=0)
    g, eps, instr, a1 = _toy(tmp_path)
    full = train(a1, NavEnv(lambda _: g, 4), pairs(eps), instr, {}, s, RLParams(), 0, tmp_path / "a")
    g, eps, instr, a2 = _toy(tmp_path)
    half = Schedule(**{**s.__dict__, "iterations": 3})
    train(a2, NavEnv(lambda _: g, 4), pairs(eps), instr, {}, half, RLParams(), 0, tmp_path / "b")
    g, eps, instr, a3 = _toy(tmp_path)  # a fresh process would start from new weights: the checkpoint wins
    resumed = train(a3, NavEnv(lambda _: g, 4), pairs(eps), instr, {}, s, RLParams(), 0, tmp_path / "b")
    assert [c["il"] for c in resumed] == [c["il"] for c in full]
    for (k, v), w in zip(a1.state_dict().items(), a3.state_dict().values(), strict=True):
        torch.testing.assert_close(v, w, msg=k)


class _A:
    def __init__(self, stopped: bool) -> None:
        self.stopped = stopped


def test_a2c_returns_bootstrap_only_agents_cut_off_by_the_step_limit() -> None:
    # agent 0 stops at step 1 (reward 3); agent 1 moves twice (+1, +1) and is cut off, value 5 at its end
    rewards = [np.array([1.0, 1.0]), np.array([3.0, 1.0])]
    alive = [np.array([True, True]), np.array([True, True])]
    values = [torch.zeros(2, requires_grad=True), torch.tensor([0.0, 5.0], requires_grad=True)]
    logps = [torch.zeros(2, requires_grad=True), torch.zeros(2, requires_grad=True)]
    ents = [torch.zeros(2), torch.zeros(2)]
    rl = RLParams(discount=0.9, entropy=0.0, value=0.5)
    loss = _a2c(logps, ents, values, rewards, alive, [_A(True), _A(False)], rl, 4, values[-1])
    # value errors: agent 0 returns [1 + .9 * 3, 3], agent 1 [1 + .9 * (1 + .9 * 5), 1 + .9 * 5]
    r0 = [1 + 0.9 * 3, 3.0]
    r1 = [1 + 0.9 * (1 + 0.9 * 5), 1 + 0.9 * 5]
    expect = 0.5 * ((r0[0] - 0) ** 2 + (r1[0] - 0) ** 2 + (r0[1] - 0) ** 2 + (r1[1] - 5) ** 2) / 4
    assert loss.detach().item() == pytest.approx(expect)
    # bootstrapped after the final move instead (VLN-BERT): the critic there says 2, not 5
    after = _a2c(logps, ents, values, rewards, alive, [_A(True), _A(False)], rl, 4, torch.tensor([9.0, 2.0]))
    r1 = [1 + 0.9 * (1 + 0.9 * 2), 1 + 0.9 * 2]
    expect = 0.5 * ((r0[0] - 0) ** 2 + (r1[0] - 0) ** 2 + (r0[1] - 0) ** 2 + (r1[1] - 5) ** 2) / 4
    assert after.detach().item() == pytest.approx(expect)


def test_after_move_bootstrap_reads_the_critic_where_the_last_move_led(tmp_path: Path) -> None:
    g, eps, instr, agent = _toy(tmp_path)
    seen: list[str] = []

    def visual(scan: str, vp: str) -> np.ndarray:
        seen.append(vp)
        return np.zeros((16, 8), np.float16)

    def sampled(bootstrap: str) -> tuple[float, int]:
        seen.clear()
        gen = torch.Generator().manual_seed(0)
        torch.manual_seed(0)
        out = rollout(agent.nav, agent.lang, NavEnv(lambda s: g, 1), pairs(eps), instr, {"3d": visual}, "sample",
                      RLParams(bootstrap=bootstrap), gen)
        return float(out["rl"]), len(seen)

    agent.eval()
    with torch.no_grad():
        rl_last, reads_last = sampled("last_decision")
        rl_after, reads_after = sampled("after_move")
    # one step of 2 agents, which (with this seed) both move and are cut off: after_move looks once
    # more, at the viewpoints they reached, and its bootstrap changes the loss
    assert reads_last == 2 and reads_after == 4
    assert rl_after != pytest.approx(rl_last)


def test_il_normalised_per_episode_weighs_the_sum_over_each_episodes_decisions(tmp_path: Path) -> None:
    """VLN-BERT's ml_loss / batch_size: the per-decision mean times decisions per episode."""
    from vln3d.nav.training import _iteration_loss

    g, eps, instr, agent = _toy(tmp_path)
    batch = pairs(eps)
    losses, points = {}, {}
    for norm in ("decision", "episode"):
        s = Schedule(il_weight=0.5, rl=False, il_norm=norm)
        torch.manual_seed(0)
        points[norm] = {}
        losses[norm] = float(_iteration_loss(agent, NavEnv(lambda _: g, 4), batch, instr, {}, s, RLParams(), 0, 0,
                                             None, points[norm]))
    with torch.no_grad():
        torch.manual_seed(0)
        agent.train()
        out = rollout(agent.nav, agent.lang, NavEnv(lambda _: g, 4), batch, instr, {}, "teacher")
    assert out["steps"] > len(batch)  # several decisions per episode: the two differ
    assert losses["decision"] == pytest.approx(0.5 * float(out["il"]), rel=1e-5)
    assert losses["episode"] == pytest.approx(0.5 * float(out["il"]) * out["steps"] / len(batch), rel=1e-5)


def test_rollout_feeds_zeros_without_vision_and_features_with_it(tmp_path: Path) -> None:
    g, eps, instr, agent = _toy(tmp_path, positions=False)  # the no-vision ablation's model
    agent.eval()
    seen: list[tuple[str, str]] = []

    def features(value: float):
        def visual(scan: str, vp: str) -> np.ndarray:
            seen.append((scan, vp))
            return np.full((16, 8), value, np.float16)
        return {"3d": visual}

    def il(visual) -> float:
        with torch.no_grad():
            out = rollout(agent.nav, agent.lang, NavEnv(lambda s: g, 3), pairs(eps), instr, visual, "teacher")
        return float(out["il"])

    blind = il({})
    assert seen == []
    assert il(features(0.0)) == pytest.approx(blind)  # no vision = zeros in place of F_sem
    assert seen[:2] == [("toy", g.ids[0])] * 2  # read by (scan, viewpoint) at every step
    assert il(features(1.0)) != pytest.approx(blind)  # the features reach the decision
    assert math.isfinite(blind)


def test_token_positions_tell_the_agent_which_way_the_target_is(tmp_path: Path) -> None:
    """One text for both episodes; the target's F_sem cell (east or north of the start) is the
    only difference. With egocentric token positions the agent learns both; without them the 16
    tokens are a bag, both episodes look alike and at most one can succeed."""
    east, north = 3 * 4 + 2, 2 * 4 + 3  # cells centred at (6, 2) and (2, 6): token = ix * 4 + iy

    def visual(scan: str, vp: str) -> np.ndarray:
        f = np.zeros((16, 8), np.float16)
        if vp == f"{0:032x}":
            f[east if scan == "toy" else north] = 1.0
        return f

    def sr(positions: bool) -> float:
        g, eps, instr, agent = _toy(tmp_path / str(positions), positions, same_text=True)
        g2 = star_graph("toy2")
        eps = [eps[0], Episode(2, "toy2", eps[1].path, 0.0, ("north",), 4.0)]
        env = NavEnv({"toy": g, "toy2": g2}.__getitem__, max_steps=4)
        s = Schedule(iterations=120, batch_size=2, lr=3e-3, il_weight=1.0, rl=False, checkpoint_every=120,
                     eval_every=0)
        train(agent, env, pairs(eps), instr, {"3d": visual}, s, RLParams(), 0, tmp_path / f"w{positions}")
        return evaluate_splits(agent, env, {"toy": eps}, instr, {"3d": visual})[0]["toy"]["sr"]

    assert sr(True) == 1.0
    assert sr(False) <= 0.5


def test_token_positions_are_relative_to_the_heading() -> None:
    from vln3d.nav.model import token_positions

    p = token_positions(np.array([math.pi / 4, 0.0, math.pi]), 16, 8.0)
    assert p.shape == (3, 16, 3)
    np.testing.assert_allclose(p[0, 15], [0.0, 1.0, math.hypot(6, 6) / 8], atol=1e-6)  # (6, 6) dead ahead
    np.testing.assert_allclose(p[1, 11, :2], [math.sin(math.atan2(2, 6)), math.cos(math.atan2(2, 6))], atol=1e-6)
    np.testing.assert_allclose(p[2, 0, :2], [math.sin(math.pi / 4), math.cos(math.pi / 4)], atol=1e-6)  # right-front
    with pytest.raises(ValueError, match="square grid"):
        token_positions(np.zeros(1), 12, 8.0)


def test_a_ragged_instruction_cache_trains_exactly_as_the_padded_one(tmp_path: Path) -> None:
    """encode_instructions' ragged layout (each instruction's own tokens) against the padded one
    whose rows' tails hold other values (BERT's states of the padding): the same weights, bit for bit."""
    from vln3d.formats import RaggedValue

    g, eps, _, _ = _toy(tmp_path)
    padded = np.random.default_rng(1).normal(size=(2, 6, 32)).astype(np.float16)
    lengths = np.array([4, 5], np.int16)  # both shorter than the padded width: the tails differ
    ragged = RaggedValue.from_rows([padded[i, :n] for i, n in enumerate(lengths)], np.float16, (32,))
    index = {"toy": {"instr_ids": ["1_0", "2_0"]}}
    s = Schedule(iterations=4, batch_size=2, lr=1e-3, rl=True, checkpoint_every=10, eval_every=0)
    weights = []
    for name, states in (("padded", padded), ("ragged", ragged)):
        agent = tiny_agent()
        instr = Instructions({"toy": states}, {"toy": lengths}, index, width=6)
        train(agent, NavEnv(lambda _: g, 4), pairs(eps), instr, {}, s, RLParams(), 0, tmp_path / name)
        weights.append(agent.state_dict())
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert not torch.equal(weights[0]["lang.layer.output.dense.weight"],
                           tiny_agent().state_dict()["lang.layer.output.dense.weight"])  # it did train


def _rgb_star(tmp_path: Path):
    """An RGB* agent (3D teacher branch + acting RGB branch) with the toy's language layer, a
    trained-3D-navigator file of other random weights as its teacher, and its params."""
    from dataclasses import replace

    from safetensors.torch import load_file, save_file

    from vln3d.nav.configs import NavigatorConfig
    from vln3d.stages.train_navigator import Params, policy

    cfg = NavigatorConfig(hidden=32, heads=2, visual_dim=8, text_dim=32, dropout=0.0, positions=False)
    torch.manual_seed(1)
    teacher = tiny_agent(language_dropout=0.0)
    for t in teacher.parameters():  # other weights than the student's start
        torch.nn.init.normal_(t, std=0.2)
    save_file({k: v.contiguous() for k, v in teacher.state_dict().items()}, tmp_path / "teacher.safetensors")
    student = tiny_agent(language_dropout=0.0)
    student.nav = policy("rgb", cfg, "logits", {"s": np.zeros((1, 36, 8), np.float32)}, teacher=True)
    p = Params(visual="rgb", model=cfg, teacher_weights=str(tmp_path / "teacher.safetensors"),
               schedule=replace(Schedule(), distill_iterations=1))
    return student, teacher, p, {"teacher": load_file(str(tmp_path / "teacher.safetensors"))}


def test_a_teacher_of_its_own_brings_its_3d_branch_and_language_layer_not_the_students(tmp_path: Path) -> None:
    """``teacher_weights``: the RGB* student keeps the language layer it starts with (row 2's),
    the teacher's 3D branch comes from the file and reads the instruction with the file's own
    language layer; the distillation targets are the teacher's reading."""
    from vln3d.nav.rollout import encode_text
    from vln3d.stages.train_navigator import _load_init, _teacher

    student, teacher, p, files = _rgb_star(tmp_path)
    lang_before = {k: v.clone() for k, v in student.lang.state_dict().items()}
    assert _load_init(student, files, p, ("3d", "rgb")) == ["3d"]
    teacher_lang = _teacher(student, files, p)
    assert all(torch.equal(v, lang_before[k]) for k, v in student.lang.state_dict().items())
    assert all(torch.equal(v, teacher.lang.state_dict()[k]) for k, v in teacher_lang.state_dict().items())
    assert all(torch.equal(v, teacher.nav.state_dict()[f"branches.3d.{k}"])
               for k, v in student.nav.branches["3d"].state_dict().items())
    assert not any(t.requires_grad for t in teacher_lang.parameters()) and not teacher_lang.training
    g, eps, instr, _ = _toy(tmp_path)
    env, visual = NavEnv(lambda _: g, 4), {"rgb": lambda scan, vp: np.zeros((36, 8), np.float32)}
    student.eval()
    with torch.no_grad():
        text = encode_text(student.lang, instr, ["1_0", "2_0"])

        def distill(teacher_text):
            return float(rollout(student.nav, student.lang, env, pairs(eps), instr, visual, "teacher", text=text,
                                 distill=("3d", "rgb"), teacher_text=teacher_text)["distill"])

        shared = distill(None)
        assert distill(text) == shared  # the student's own reading: as without a teacher language layer
        assert abs(distill(encode_text(teacher_lang, instr, ["1_0", "2_0"])) - shared) > 1e-4


def test_a_teacher_file_is_refused_without_distillation_or_without_a_3d_branch(tmp_path: Path) -> None:
    from dataclasses import replace

    from vln3d.stages.train_navigator import _load_init

    student, _, p, weights = _rgb_star(tmp_path)
    with pytest.raises(ValueError, match=r"teacher_weights is a distillation teacher: it needs "
                                         r"schedule\.distill_iterations > 0"):
        _load_init(student, weights, replace(p, schedule=Schedule()), None)
    lang_only = {k: v for k, v in weights["teacher"].items() if k.startswith("lang.")}
    with pytest.raises(ValueError, match=r"teacher_weights .*teacher.safetensors has no 3d branch to distil from"):
        _load_init(student, {"teacher": lang_only}, p, ("3d", "rgb"))


def test_a_teacher_file_that_is_not_there_is_named_by_its_key(tmp_path: Path) -> None:
    from vln3d.pipeline.stage import Partition, SourceContext
    from vln3d.stages.train_navigator import STAGE, Params

    p = Params(teacher_weights=str(tmp_path / "gone.safetensors"))
    with pytest.raises(SourceError, match=r"train_navigator.teacher_weights '.*gone.safetensors' is not a file: "
                                          r"give a trained 3D navigator"):
        STAGE.sources["teacher"].resolve(Partition(), p, SourceContext(tmp_path))
    assert STAGE.sources["teacher"].resolve(Partition(), Params(), SourceContext(tmp_path)) == {}
