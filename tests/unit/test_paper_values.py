"""configs/paper.yaml holds every value the paper states, as it states it (one row per value, each
citing the paper's section), and the values of the work it says it follows where it is silent."""

from __future__ import annotations

from pathlib import Path

import pytest

from vln3d.cli.common import COMMAND_SECTIONS
from vln3d.config import load_config
from vln3d.pipeline import Engine

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
VAL_UNSEEN = {"2azQ1b91cZZ", "8194nk5LbLH", "EU6Fwq7SyZv", "QUCTc6BB5sX", "TbHJrupSAjP", "X7HyMhZNoso",
              "Z6MFQCViBuw", "oLBMNvg9in8", "pLe4wQe7qrG", "x8F5xyUWy9e", "zsNo4HB9uLZ"}
TEST = {"2t7WUuJeko7", "5ZKStnWn8Zo", "ARNzJeq3xxb", "RPmz2sHmrrY", "UwV83HsGsw3", "Vt2qJdWjCF2", "WYY7iVyf5p8",
        "YFuZgdQ5vWj", "YVUC4YcDtcY", "fzynW3qQPVF", "gYvKGZ5eRqb", "gxdoqLR6rwA", "jtcxE69GiFV", "pa4otMbVnkk",
        "q9vSo1VnCiC", "rqfALeAoiTq", "wc2JMjhGNzB", "yqstnuAEVhm"}

# (section of the paper, what it says, dotted key, value)
PAPER = [
    ("§3.1", "Swin Transformer trained on ADE20k: a learned segmenter", "segment.segmenter", "hf"),
    ("§3.1", "projected into 3D using depth (every pixel)", "project.stride", 1),
    ("§3.1", "0.125 m for the X and Y axes", "voxelize.voxel_xy", 0.125),
    ("§3.1", "0.25 m for the Z-axis", "voxelize.voxel_z", 0.25),
    ("§3.1", "+-8 m horizontally", "voxelize.half_extent_xy", 8.0),
    ("§3.1", "+-4 m vertically", "voxelize.half_extent_z", 4.0),
    ("§3.1", "150 ADE20K classes", "voxelize.num_classes", 150),
    ("§3.1", "150 x 128 x 128 x 32 input", "pretrain.encoder.grid", (128, 128, 32)),
    ("§3.1", "150 semantic channels in", "pretrain.encoder.in_channels", 150),
    ("§3.1", "F_sem is 2048 x 4 x 4", "pretrain.encoder.out_channels", 2048),
    ("§3.1", "F_sem is 2048 x 4 x 4", "pretrain.encoder.out_xy", 4),
    ("§3.1", "the region-query head of Eqs. 1-3", "pretrain.head.kind", "attention"),
    ("§3.1", "a concatenated 2048-d vector q", "pretrain.head.dim", 2048),
    ("§3.1", "negatives truncated to the positives per class", "pretrain.train_on", "paper"),
    ("§3.1", "noise and affine augmentation", "pretrain.augment", True),
    ("§4.1", "64 attention heads", "pretrain.head.heads", 64),
    ("§4.1", "hidden size 1024", "pretrain.head.hidden", 1024),
    ("§4.1", "AdamW, learning rate 4e-5 (pretraining)", "pretrain.lr", 4e-5),
    ("§4.1", "hidden size 1024 for all navigation layers", "train_navigator.model.hidden", 1024),
    ("§4.1", "... for all hidden layers: the critic's too", "train_navigator.model.critic_hidden", 1024),
    ("§3.2", "BERT: 768-d tokens", "train_navigator.model.text_dim", 768),
    ("§3.2", "f_L*, the sentence-level feature", "train_navigator.sentence", "cls"),
    ("§3.3", "K^V, V^V = the 2048-d 3D semantic tokens", "train_navigator.model.visual_dim", 2048),
    ("§3.3", "no token positions on F_sem", "train_navigator.model.positions", False),
    ("§3.3", "IL + A2C", "train_navigator.schedule.rl", True),
    ("§4.1", "batch size 256", "train_navigator.schedule.batch_size", 256),
    ("§4.1", "AdamW, 1e-5 in stage 2 (R2R train)", "train_navigator.schedule.lr", 1e-5),
    ("Table 2", "15 actions", "train_navigator.max_steps", 15),
    ("Table 2", "evaluated with 15 actions (30: row 6)", "train_navigator.eval_max_steps", 15),
]
# where the paper is silent: what it says it follows (§3.3: Recurrent VLN-BERT for the IL/RL
# balance and the reward shaping, RCM's A2C)
FOLLOWED = [
    ("§3.3 -> VLN-BERT", "--mlWeight 0.2", "train_navigator.schedule.il_weight", 0.2),
    ("§3.3 -> VLN-BERT", "ml_loss / batch_size: IL per episode", "train_navigator.schedule.il_norm", "episode"),
    ("§3.3 -> VLN-BERT", "gamma 0.9", "train_navigator.rl.discount", 0.9),
    ("§3.3 -> VLN-BERT", "entropy 0.01", "train_navigator.rl.entropy", 0.01),
    ("§3.3 -> VLN-BERT", "critic weight 0.5", "train_navigator.rl.value", 0.5),
    ("§3.3 -> VLN-BERT", "bootstrap with the critic after the final move", "train_navigator.rl.bootstrap",
     "after_move"),
]


def _load(name: str) -> Engine:
    """A config of configs/ as every command but `pipeline ablate` reads it (its section left alone)."""
    return Engine.from_config(load_config(CONFIGS / name), ignore=COMMAND_SECTIONS)


def _get(params: dict, dotted: str):
    stage, *path = dotted.split(".")
    value = params[stage]
    for part in path:
        value = getattr(value, part)
    return value


@pytest.fixture(scope="module")
def paper() -> Engine:
    return _load("paper.yaml")


@pytest.mark.parametrize("section, says, key, value", PAPER + FOLLOWED, ids=[r[2] for r in PAPER + FOLLOWED])
def test_paper_yaml_holds_the_value_the_paper_states(paper: Engine, section: str, says: str, key: str,
                                                     value: object) -> None:
    assert _get(paper.params, key) == value, f"{section} ({says}): {key}"


def test_pretraining_holds_out_every_scan_of_val_unseen_and_test(paper: Engine) -> None:
    assert set(paper.params["pretrain"].val_scans) == VAL_UNSEEN | TEST


def test_the_segmenter_is_a_local_checkpoint_and_never_the_mesh_oracle() -> None:
    for name in ("paper.yaml", "paper-stage1.yaml", "paper-stage3.yaml", "paper-positions.yaml"):
        eng = _load(name)
        assert eng.params["segment"].segmenter == "hf" and eng.params["segment"].model_dir, name


def test_token_positions_are_a_named_extension_in_their_own_config() -> None:
    ext = _load("paper-positions.yaml")
    assert ext.params["train_navigator"].model.positions is True
    assert ext.manifests_root != _load("paper.yaml").manifests_root


def test_stage_3_is_3d_plus_rgb_star_from_the_stage_2_weights() -> None:
    eng = _load("paper-stage3.yaml")
    nav = eng.params["train_navigator"]
    assert nav.visual == "f_sem+rgb" and nav.schedule.distill_iterations > 0 and nav.init_weights
    assert nav.fusion == "attention"  # §3.4: one navigator, the same attention on both, averaged
    assert "places365" in eng.params["rgb_features"].tsv.lower() and eng.params["rgb_features"].dim == 2048
    # the 3D units are paper.yaml's: the same params, so the same keys
    base = _load("paper.yaml")
    for stage in ("segment", "project", "voxelize", "sample_queries", "pretrain", "encode"):
        assert eng.params_digests[stage] == base.params_digests[stage], stage


# docs/paper.md's departures whose last column names a key: paper.yaml (or the paper config that
# runs that part) sets it, or the row says why paper.yaml keeps ours
REVERTED = [("1", "paper.yaml", "segment.segmenter", "hf"), ("3", "paper.yaml", "train_navigator.model.hidden", 1024),
            ("4", "paper.yaml", "pretrain.head.kind", "attention"),
            ("5", "paper.yaml", "train_navigator.model.positions", False),
            ("12", "paper.yaml", "project.far_m", 12.0),
            ("14", "paper.yaml", "train_navigator.schedule.il_norm", "episode"),
            ("15", "paper.yaml", "train_navigator.rl.bootstrap", "after_move"),
            ("16", "paper.yaml", "project.stride", 1),
            ("18", "paper-stage3.yaml", "train_navigator.fusion", "attention"),
            ("18", "paper-ablation.yaml", "train_navigator.fusion", "attention"),
            ("22", "paper.yaml", "train_navigator.model.critic_hidden", 1024)]
KEPT = ("8", "9", "10")


def _departures() -> dict[str, str]:
    doc = (CONFIGS.parent / "docs" / "paper.md").read_text()
    return {ln.split("|")[1].strip(): ln for ln in doc.splitlines() if ln.startswith("| ") and ln.split("|")[1].strip()
            .isdigit()}


@pytest.mark.parametrize("row, config, key, value", REVERTED, ids=[f"{r[0]}-{r[2]}" for r in REVERTED])
def test_paper_configs_revert_each_departure_the_doc_says_they_revert(row: str, config: str, key: str,
                                                                      value: object) -> None:
    line = _departures()[row]
    assert "paper.yaml keeps" not in line
    assert key.split(".")[-1] in line, f"docs/paper.md row {row} names {key}"
    assert _get(_load(config).params, key) == value


def test_the_departures_paper_yaml_keeps_say_why_and_are_kept() -> None:
    rows = _departures()
    assert [r for r, ln in rows.items() if "**paper.yaml keeps**" in ln] == list(KEPT)
    paper = _load("paper.yaml").params
    assert paper["train_navigator"].model.dropout == 0.1 and paper["train_navigator"].schedule.clip == 2.0
    assert paper["pretrain"].encoder.widths[-1] == 512
    # and the silent ones found by the last audit are rows now: the order of augmentation and
    # balance (21), the critic (22)
    assert "after the balanced draw" in rows["21"] and "critic" in rows["22"]


@pytest.mark.parametrize("config", ["paper-stage3.yaml", "paper-ablation.yaml", "paper-stage1-rgb.yaml",
                                    "ablation.yaml"])
def test_the_rgb_branch_sees_each_view_with_its_angle_feature(config: str) -> None:
    """Whatever ``positions`` says of F_sem's tokens, the 36 views keep their heading/elevation
    (EnvDrop's angle feature): the attention knows which view lies toward which candidate."""
    import numpy as np

    from vln3d.stages.train_navigator import policy

    nav = _load(config).params["train_navigator"]
    rgb = {"s": np.zeros((1, 36, 16), np.float32)}
    model = policy("f_sem+rgb", nav.model, nav.fusion, rgb)
    assert model.branches["rgb"].vis_pos is not None and model.branches["rgb"].cfg.tokens == "views"
    assert model.branches["3d"].cfg.positions == nav.model.positions  # F_sem's tokens as the config says


def test_row_3_starts_from_row_2s_initialisation_and_adds_only_distillation() -> None:
    """Table 2 at the paper's scale: RGB* (row 3) starts from exactly what RGB (row 2) starts from
    (stage 1 with RGB features, its language layer included) and adds the distillation from row
    1's trained weights (their 3D branch, read with their own language layer)."""
    from pathlib import Path

    from vln3d.experiments.ablate import setting_config, split_config

    base, params = split_config(load_config(CONFIGS / "paper-ablation.yaml"))
    teacher = Path("out/paper-ablation/3d.safetensors")
    rows = {k: setting_config(base, k, params, teacher).sections["train_navigator"] for k in ("RGB", "RGB*", "3D")}
    assert rows["RGB"]["init_weights"] == rows["RGB*"]["init_weights"] == params.rgb_init != ""
    assert rows["RGB*"]["teacher_weights"] == str(teacher) and "teacher_weights" not in rows["RGB"]
    assert rows["3D"]["init_weights"] == "models/navigator-stage1.safetensors"
    assert rows["RGB*"]["schedule"]["distill_iterations"] == params.distill_iterations > 0
    assert rows["RGB"]["schedule"]["distill_iterations"] == 0 == rows["3D"]["schedule"]["distill_iterations"]


def test_stage_1_with_rgb_is_stage_1_but_for_the_visual_feature() -> None:
    s1 = _load("paper-stage1.yaml")
    rgb = _load("paper-stage1-rgb.yaml")
    a, b = s1.params["train_navigator"], rgb.params["train_navigator"]
    assert b.visual == "rgb" and a.visual == "f_sem"
    assert (a.train_split, a.schedule, a.model, a.rl, a.init_weights) == (b.train_split, b.schedule, b.model, b.rl,
                                                                           b.init_weights)
    assert s1.params["encode_instructions"] == rgb.params["encode_instructions"]
