"""Every torch stage runs where ``device`` says, checked on a CPU (no GPU is needed to catch what
only a GPU would show, tests/helpers/device_audit.py):

- one run of the RGB pipeline's seven torch stages (segment with a learned model, rgb_extract,
  pretrain, encode, encode_instructions, train_navigator with distillation and A2C,
  evaluate_navigator) under the device audit: no factory call without a device, no host tensor
  meeting a device tensor (a parameter left on the CPU shows as one), no numpy() of a device
  tensor, and in the navigator's step loop no host sync beyond the one per step its decisions
  need (the lines marked ``# sync: per step``; ``# sync: per rollout`` once a rollout);
- every run record says what it ran on (``runtime``);
- a checkpoint written on a GPU resumes on a CPU (``map_location``), and back;
- the navigator at the paper's sizes, built on the ``meta`` device: its parameter count and its
  activation memory at batch 256 (no memory is allocated)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from device_audit import DeviceAudit
from test_navigation_pipeline import TINY_NAV, TINY_PRETRAIN

from conftest import new_engine
from tiny_models import rgb_world, tiny_segmenter
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import outputs, unit_record
from vln3d.stages import rgb_pipeline

pytestmark = pytest.mark.slow  # the slow training loops: `make test-slow` (CI runs it after `make test`)

REPO = Path(__file__).resolve().parents[2]
TORCH_STAGES = ("segment", "rgb_extract", "pretrain", "encode", "encode_instructions", "train_navigator",
                "evaluate_navigator")
STEP_MODULES = ("nav/rollout.py", "nav/model.py", "nav/fusion.py", "nav/language.py", "nav/env.py")


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("devices")
    data, r18 = rgb_world(root)
    return {"root": root, "data": data, "r18": r18, "segmenter": tiny_segmenter(root / "segmenter")}


def _engine(world: dict[str, Path], store: str, nav: dict, **every: object) -> Engine:
    """The RGB pipeline on the world's scan; ``every``: settings of all seven torch stages."""
    sections = {"segment": {"segmenter": "hf", "model_dir": str(world["segmenter"]), "device": "cpu"},
                # baselines off: they are host code by design (numpy and CPU torch from numpy, never
                # on the stage's device); the audit would class box_features' factory given
                # device=queries.device (a host tensor's) as a device tensor
                "pretrain": {**TINY_PRETRAIN, "steps": 1, "eval_every": 1, "checkpoint_every": 1, "baselines": False},
                "rgb_extract": {"backbone": "resnet18", "weights": str(world["r18"]), "view_width": 40,
                                "view_height": 30, "input_size": 32},
                "train_navigator": {**TINY_NAV, **nav}, "evaluate_navigator": {"splits": ["val_seen"]}}
    for stage in TORCH_STAGES:
        sections.setdefault(stage, {}).update(every)
    return new_engine(world["root"], sections=sections, pipeline=rgb_pipeline(), store=str(world["root"] / store),
                      manifests=str(world["root"] / store / "m"), data_root=world["data"])


@pytest.fixture(scope="module")
def audited(world: dict[str, Path]) -> dict:
    """A 3D teacher trained first (not audited), then every torch stage on a new store under the
    audit: the navigator distils its RGB branch from the teacher, then trains both with IL + A2C."""
    import vln3d.nav.env as env
    import vln3d.nav.rollout as rollout
    from vln3d.models.segmenters import hf_segmenter

    teacher = _engine(world, "teacher", {"visual": "f_sem"})
    assert run(teacher, stages=["train_navigator"], progress=False).ok
    weights = world["root"] / "teacher.safetensors"
    weights.write_bytes(Path(outputs(teacher, "train_navigator@*")["weights"]).read_bytes())
    nav = {"visual": "f_sem+rgb", "fusion": "attention", "teacher_weights": str(weights),
           "schedule": {**TINY_NAV["schedule"], "iterations": 1, "distill_iterations": 1, "eval_every": 1}}
    eng = _engine(world, "audited", nav)
    counts = {"steps": 0, "rollouts": 0}
    step, a2c = env.NavEnv.step, rollout._a2c

    def counted_step(self, *a, **k):
        counts["steps"] += 1
        return step(self, *a, **k)

    def counted_a2c(*a, **k):
        counts["rollouts"] += 1
        return a2c(*a, **k)

    env.NavEnv.step, rollout._a2c = counted_step, counted_a2c
    hf_segmenter.cache_clear()  # the teacher's run loaded the segmenter outside the audit
    try:
        with DeviceAudit() as audit:
            report = run(eng, progress=False)
    finally:
        env.NavEnv.step, rollout._a2c = step, a2c
    assert report.ok, report.failures
    return {"engine": eng, "audit": audit, "report": report, **counts}


def test_every_torch_stage_ran_under_the_audit_without_a_device_mistake(audited: dict) -> None:
    ran = {s.stage: s.ran for s in audited["report"].stages}
    assert all(ran[stage] >= 1 for stage in TORCH_STAGES), ran  # computed under the audit, not found
    assert audited["audit"].problems == [], "\n".join(audited["audit"].problems)


def test_the_step_loop_syncs_only_where_its_decisions_need_it(audited: dict) -> None:
    audit = audited["audit"]
    per_step, per_rollout = 0, 0
    for module in STEP_MODULES:
        for where, n in audit.syncs_in(module):
            if where[2] == "frozen_states":  # encode_instructions' own loop, not the navigator's steps
                continue
            mark = audit.marker(where)
            assert mark in ("per step", "per rollout"), f"a host sync in the step loop: {where} ({n} times)"
            per_step += n if mark == "per step" else 0
            per_rollout += n if mark == "per rollout" else 0
    assert 0 < per_step <= audited["steps"]  # argmax / sampling: one copy of the batch's decision a step
    assert per_rollout <= audited["rollouts"]


def _unit(eng: Engine, stage: str) -> str:
    """One unit of ``stage`` on the world's scan (its first viewpoint's for per-viewpoint stages)."""
    per = eng.pipeline.stage(stage).per
    scan = "synth000000"
    return {"viewpoint": f"{stage}@{scan}/{eng.universe[scan][0]}", "scan": f"{stage}@{scan}"}.get(per, f"{stage}@*")


def test_every_torch_stage_records_what_it_ran_on(audited: dict) -> None:
    eng = audited["engine"]
    for stage in TORCH_STAGES:
        _, rec = unit_record(eng, _unit(eng, stage))
        assert rec["runtime"]["device"] == "cpu" and rec["runtime"]["precision"] == "fp32", (stage, rec.get("runtime"))
    assert json.dumps(rec["runtime"])  # plain JSON


@pytest.mark.filterwarnings("ignore:for .*copying from a non-meta parameter")
def test_a_checkpoint_written_on_a_gpu_resumes_on_the_cpu(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The optimizer state as a CUDA run saves it (its storages tagged cuda:0) loads on this
    CPU-only machine, onto the parameters' device; the weights (safetensors) carry no device."""
    import torch.serialization as ser

    from vln3d.checkpoint import load_checkpoint, save_checkpoint

    model = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(model.parameters())
    model(torch.ones(1, 3)).sum().backward()
    opt.step()
    monkeypatch.setattr(ser, "location_tag", lambda storage: "cuda:0")  # what torch.save writes on a GPU
    save_checkpoint(tmp_path, model, opt, "w.safetensors", {"iteration": 1})
    monkeypatch.undo()
    with pytest.raises(RuntimeError, match="CUDA"):  # what a load without map_location does here
        torch.load(tmp_path / "optim.pt", weights_only=True)
    fresh = torch.nn.Linear(3, 2)
    opt2 = torch.optim.AdamW(fresh.parameters())
    assert load_checkpoint(tmp_path, fresh, opt2, "w.safetensors") == {"iteration": 1}
    assert torch.equal(fresh.weight, model.weight)
    state = opt2.state_dict()["state"][0]
    assert state["exp_avg"].device == fresh.weight.device and torch.equal(state["exp_avg"],
                                                                          opt.state_dict()["state"][0]["exp_avg"])
    # and onto another device than the one it was saved from (meta stands for the GPU here)
    meta = torch.nn.Linear(3, 2, device="meta")
    opt3 = torch.optim.AdamW(meta.parameters())
    load_checkpoint(tmp_path, meta, opt3, "w.safetensors")
    assert opt3.state_dict()["state"][0]["exp_avg"].device.type == "meta"


def test_the_navigator_at_the_papers_sizes_on_the_meta_device() -> None:
    """configs/paper.yaml's navigator (hidden 1024, 8 heads, F_sem 2048, BERT's 768-d last layer,
    the 1024-wide critic) built without memory: its size, and what one IL rollout of batch 256
    keeps for backward (benchmarks/navigator.py prints the same)."""
    from vln3d.config import load_config
    from vln3d.nav.costs import activation_bytes, sized_agent

    model = Engine.from_config(load_config(REPO / "configs" / "paper.yaml")).params["train_navigator"].model
    agent = sized_agent(model, "meta")
    n = sum(p.numel() for p in agent.parameters())
    assert all(p.device.type == "meta" for p in agent.parameters())
    nav = sum(p.numel() for p in agent.nav.parameters())
    lang = sum(p.numel() for p in agent.lang.parameters())
    assert lang == 7_087_872  # one bert-base encoder layer: 4 x 768^2 + 2 x 768 x 3072 + biases and norms
    assert nav == _paper_navigator_parameters() and n == nav + lang
    act = activation_bytes(agent, batch=256, steps=15)
    assert 1e9 < act < 50e9, act  # GB-scale: one rollout of 256 episodes keeps activations for 15 steps


def _paper_navigator_parameters(d: int = 1024, text: int = 768, vis: int = 2048, angle: int = 128) -> int:
    """The 3DSR navigator's parameter count from its definition (nav/model.py), by hand."""
    lin = lambda i, o: i * o + o  # noqa: E731
    norm = 2 * d
    psi = lin(2 * d, d) + lin(d, d) + norm
    attn = lin(d, d) + lin(d, 2 * d) + lin(d, d) + psi
    return (lin(text, d) + norm + lin(vis, d) + norm + lin(text, 3 * d) + 3 * attn
            + 4 * d * (d + angle) + 4 * d * d + 2 * 4 * d  # LSTMCell: W_ih, W_hh, two biases
            + d * angle + angle + lin(d, d) + lin(d, 1))  # bilinear (no bias), STOP, critic 1024 -> 1


def test_to_device_keeps_a_cpu_array_without_a_copy() -> None:
    from vln3d.devices import to_device

    a = np.arange(12, dtype=np.float32).reshape(3, 4)[:, :2]
    t = to_device(a, torch.device("cpu"))
    assert t.data_ptr() == a.ctypes.data and t.stride() == (4, 1)  # the same memory and strides


def test_bf16_runs_every_torch_stage_under_keys_of_its_own(world: dict[str, Path]) -> None:
    """``precision: bf16`` on all seven stages (autocast, here on the CPU): each runs (the sparse
    convolutions, the segmenter, the ResNet, BERT's layers, the navigator with IL + A2C and its
    evaluation), under another key than fp32's, and each record says bf16."""
    nav = {"visual": "f_sem+rgb", "fusion": "attention"}
    fp32, bf16 = _engine(world, "bf16", nav), _engine(world, "bf16", nav, precision="bf16")
    report = run(bf16, progress=False)
    assert report.ok, report.failures
    ran = {s.stage: s.ran for s in report.stages}
    for stage in TORCH_STAGES:
        assert ran[stage] >= 1 and fp32.params_digests[stage] != bf16.params_digests[stage], stage
        _, rec = unit_record(bf16, _unit(bf16, stage))
        assert rec["runtime"]["precision"] == "bf16", stage
    assert outputs(bf16, "evaluate_navigator@*")["metrics"]["splits"]["val_seen"]["episodes"] > 0
