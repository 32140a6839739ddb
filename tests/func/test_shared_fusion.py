"""The paper's fusion (§3.4): one navigator, the same attention operations on the 3D and the RGB
features, their results averaged (vln3d.nav.fusion.Shared), beside the two-navigator logit average."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from test_navigator import _toy

from vln3d.nav.env import NavEnv
from vln3d.nav.fusion import Fused, Shared, single
from vln3d.nav.model import NavigatorConfig
from vln3d.nav.rollout import rollout
from vln3d.nav.training import Agent, pairs

CFG = NavigatorConfig(hidden=32, heads=2, visual_dim=8, text_dim=32, dropout=0.0, positions=False)
RGB = NavigatorConfig(hidden=32, heads=2, visual_dim=8, text_dim=32, dropout=0.0, positions=False, tokens="views")
VISUAL_PARTS = ("vis_proj", "see", "look")


def _features(value: float, tokens: int):
    rng = np.random.default_rng(int(value * 10))
    table = {}

    def get(scan: str, vp: str) -> np.ndarray:
        if vp not in table:
            table[vp] = rng.standard_normal((tokens, 8)).astype(np.float16)
        return table[vp]

    return get


def _il(nav, lang, g, eps, instr, visual, distill=None) -> torch.Tensor:
    lang.eval()  # no dropout: runs compare
    out = rollout(nav, lang, NavEnv(lambda s: g, 3), pairs(eps), instr, visual, "teacher", distill=distill)
    return out["distill"] if distill else out["il"]


def test_a_shared_navigator_with_identical_branches_is_the_single_navigator(tmp_path: Path) -> None:
    """Averaging the same attention over two copies of one input gives that one navigator back."""
    g, eps, instr, agent = _toy(tmp_path)
    torch.manual_seed(0)
    one = single(CFG)
    both = Shared({"3d": CFG, "rgb": CFG}, ("3d", "rgb"))
    both.branches["3d"].load_state_dict(one.branches["3d"].state_dict())
    both.branches["rgb"].load_state_dict(one.branches["3d"].state_dict())
    f = _features(1.0, 16)
    with torch.no_grad():
        alone = _il(one, agent.lang, g, eps, instr, {"3d": f})
        fused = _il(both, agent.lang, g, eps, instr, {"3d": f, "rgb": f})
    assert float(fused) == pytest.approx(float(alone), rel=1e-5)


def test_each_branch_reaches_the_decision_through_the_shared_core(tmp_path: Path) -> None:
    g, eps, instr, agent = _toy(tmp_path)
    torch.manual_seed(0)
    nav = Shared({"3d": CFG, "rgb": RGB}, ("3d", "rgb"))
    with torch.no_grad():
        base = float(_il(nav, agent.lang, g, eps, instr, {"3d": _features(1.0, 16), "rgb": _features(2.0, 36)}))
        other_rgb = float(_il(nav, agent.lang, g, eps, instr, {"3d": _features(1.0, 16), "rgb": _features(3.0, 36)}))
        other_3d = float(_il(nav, agent.lang, g, eps, instr, {"3d": _features(4.0, 16), "rgb": _features(2.0, 36)}))
    assert other_rgb != pytest.approx(base) and other_3d != pytest.approx(base)
    # one LSTM: the RGB branch's own core is never used
    loss = _il(nav, agent.lang, g, eps, instr, {"3d": _features(1.0, 16), "rgb": _features(2.0, 36)})
    loss.backward()
    rgb = nav.branches["rgb"]
    assert all(p.grad is None for p in rgb.lstm.parameters()) and all(p.grad is None for p in rgb.read.parameters())
    assert all(p.grad is not None for part in VISUAL_PARTS for p in getattr(rgb, part).parameters())


def test_distillation_into_the_shared_rgb_attention_leaves_the_3d_navigator_alone(tmp_path: Path) -> None:
    g, eps, instr, agent = _toy(tmp_path)
    torch.manual_seed(0)
    nav = Shared({"3d": CFG, "rgb": RGB}, ("3d", "rgb"))
    loss = _il(nav, agent.lang, g, eps, instr, {"3d": _features(1.0, 16), "rgb": _features(2.0, 36)},
               distill=("3d", "rgb"))
    loss.backward()
    teacher = [p for p in nav.branches["3d"].parameters() if p.grad is not None and p.grad.abs().sum() > 0]
    assert teacher == []  # the core and the 3D attention are the teacher: no gradient reaches them
    rgb = nav.branches["rgb"]
    assert all(p.grad is not None for part in ("vis_proj", "look") for p in getattr(rgb, part).parameters())


def test_a_3d_export_initialises_the_shared_navigator(tmp_path: Path) -> None:
    """The parameter names are the two-navigator ones: a 3D run's weights load into the 3D branch."""
    torch.manual_seed(0)
    three_d = Agent(_toy(tmp_path)[3].lang, single(CFG))
    fused = Agent(three_d.lang, Shared({"3d": CFG, "rgb": RGB}, ("3d", "rgb")))
    missing, unexpected = fused.load_state_dict(three_d.state_dict(), strict=False)
    assert unexpected == [] and missing and all(k.startswith("nav.branches.rgb.") for k in missing)
    assert set(Fused({"3d": CFG, "rgb": RGB}, ("3d", "rgb")).state_dict()) == set(fused.nav.state_dict())
