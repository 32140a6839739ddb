"""Every panel of every picture has labelled axes with units; short runs are captioned as pipeline
checks; the voxel titles count what they show; legends have no repeated colours."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from vln3d.colours import distinct_colours
from vln3d.data.categories import ade20k_index, ade20k_palette
from vln3d.viz.curves import navigator_png, training_png
from vln3d.viz.voxels import voxel_png


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> list:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    saved: list = []
    real = Figure.savefig

    def keep(self, path, *a, **k):  # type: ignore[no-untyped-def]
        saved.append(self)
        return real(self, path, *a, **k)

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def _labelled(fig) -> None:  # type: ignore[no-untyped-def]
    for ax in fig.axes:  # a twin axis shares its sibling's x label
        xlabel = ax.get_xlabel() or any(s.get_xlabel() for s in ax.get_shared_x_axes().get_siblings(ax))
        assert xlabel and ax.get_ylabel(), f"unlabelled axes: {ax.get_title()!r}"
        if hasattr(ax, "get_zlabel"):
            assert ax.get_zlabel()


def _caption(fig) -> str:  # type: ignore[no-untyped-def]
    return " ".join(t.get_text() for t in fig.texts)


def test_navigator_curves_are_labelled_and_a_smoke_run_says_so(tmp_path: Path, figures: list) -> None:
    curve = [{"iteration": i, "il": 2.0 / i, "rl": 1.0 + i / 10, **({"val_seen_sr": 0.2, "val_seen_spl": 0.1}
                                                                    if i % 20 == 0 else {})} for i in range(1, 61)]
    navigator_png({"curve": curve, "final": {"val_seen": {}}, "visual": "f_sem", "empty_splits": ["val_unseen"]},
                  tmp_path / "nav.png")
    (fig,) = figures
    _labelled(fig)
    assert "60-iteration run: a pipeline check" in _caption(fig) and "val_unseen" in _caption(fig)
    assert (tmp_path / "nav.png").stat().st_size > 0


def test_pretraining_curves_are_labelled(tmp_path: Path, figures: list) -> None:
    point = {"bacc": 0.5, "acc": 0.5}
    curve = [{"step": s, "loss": 1.0 / s, **({k: point for k in ("train_paper", "val_paper", "train_matched",
                                                               "val_matched")} if s % 50 == 0 else {})}
             for s in range(1, 101)]
    training_png({"curve": curve, "final": {"val_paper": {**point, "n": 400}}, "val_viewpoints": 2,
                  "baselines": {"val_paper": {"volume_rule": {"acc": 0.55, "bacc": 0.55, "n": 400}}}},
                 tmp_path / "pre.png")
    (fig,) = figures
    _labelled(fig)
    assert "100 steps (a CPU demo" in _caption(fig) and "not distinguishable from chance" in _caption(fig)
    legend = fig.axes[1].get_legend()
    assert {"chance (0.5)", "box-size rule (val_paper)"} <= {t.get_text() for t in legend.get_texts()}


def test_voxel_picture_counts_what_it_shows_and_its_legend_colours_differ(tmp_path: Path, figures: list) -> None:
    idx = ade20k_index()
    classes = [idx[n] for n in ("wardrobe", "pillow", "armchair", "wall", "ceiling")]
    coords = np.array([[i, i, 1] for i in range(5)], dtype=np.int16)
    outputs = {"coords": coords, "offsets": np.arange(6, dtype=np.int64), "classes": np.array(classes, np.uint8),
               "counts": np.ones(5, np.uint16)}
    params = SimpleNamespace(shape=(8, 8, 4), half_extent_xy=1.0, half_extent_z=0.5, voxel_xy=0.25, voxel_z=0.25)
    voxel_png(outputs, params, tmp_path / "vox.png")
    (fig,) = figures
    _labelled(fig)
    assert "4 occupied cells shown, of 5 in the 8x8x4 grid (1 ceiling cells hidden)" in fig.axes[1].get_title()
    colours = [tuple(h.get_facecolor()[:3]) for h in fig.legends[0].legend_handles]
    assert len(colours) == 4
    assert min(np.linalg.norm(np.subtract(a, b)) for i, a in enumerate(colours) for b in colours[i + 1:]) >= 0.3


def test_distinct_colours_replaces_only_near_duplicates() -> None:
    pal = ade20k_palette() / 255.0
    idx = ade20k_index()
    three_cyans = [pal[idx[n]] for n in ("wardrobe", "pillow", "armchair")]
    assert max(np.linalg.norm(three_cyans[0] - c) for c in three_cyans[1:]) < 0.3  # the ADE20K palette's problem
    got = np.array(distinct_colours(three_cyans))
    np.testing.assert_allclose(got[0], three_cyans[0])  # the first keeps its ADE20K colour
    assert min(np.linalg.norm(got[i] - got[j]) for i in range(3) for j in range(i + 1, 3)) >= 0.3
    far = [pal[idx["wall"]], pal[idx["bed"]]]
    np.testing.assert_allclose(distinct_colours(far), far)  # nothing to fix: unchanged


def test_the_pretraining_caption_says_what_the_numbers_show() -> None:
    from vln3d.viz.curves import interval95, pretrain_caption

    assert interval95(0.6, 2000) == pytest.approx(1.96 * (0.24 / 2000) ** 0.5)
    run = {"curve": [{"step": 200, "loss": 0.5}], "val_viewpoints": 5,
           "final": {"val_paper": {"acc": 0.63, "bacc": 0.6, "n": 2000}}}
    text = pretrain_caption(run)
    assert "200 steps (a CPU demo" in text and "5 held-out viewpoints" in text
    assert "balanced accuracy 0.600 +- 0.021 (95 %, n = 2000), above chance" in text and "Without 3D" not in text
    short = {**run, "final": {"val_paper": {"acc": 0.52, "bacc": 0.52, "n": 100}}}
    assert "not distinguishable from chance" in pretrain_caption(short)
    scored = {**run, "baselines": {"val_paper": {"volume_rule": {"acc": 0.6, "bacc": 0.571, "n": 2000},
                                                 "histogram_mlp": {"acc": 0.8, "bacc": 0.798, "n": 2000}}}}
    assert ("Without 3D on the same queries: the box-size rule 0.571, the MLP on the class histogram (trained to "
            "convergence) 0.798.") in pretrain_caption(scored)
