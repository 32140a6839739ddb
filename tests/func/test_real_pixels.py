"""Image and label plumbing on real Matterport pixels: the 36 real RGB views of one viewpoint
through the `hf` segmenter (a tiny random model saved to disk, loaded through the real path),
and the 36 real semantic renders converted to ADE20K train ids through the mapping table."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from conftest import REPO, SHARED_DATA, SKIP_NO_SHARED
from tiny_models import tiny_segmenter as tiny_model
from vln3d.data.categories import ade20k_index
from vln3d.data.mapping import VOID, color_render_labels, read_table
from vln3d.errors import DataError
from vln3d.models.segmenters import HfSegmenter

VIEWS = SHARED_DATA / "matterport" / "sample" / "envdrop_semantic_views" / "17DRP5sb8fy"
VP = "10c252c90fa24ef3b698c6f54d984c5c"
TABLE = REPO / "configs" / "mappings" / "matterport_to_ade20k.tsv"  # the link to the shipped table

pytestmark = pytest.mark.skipif(not VIEWS.is_dir(), reason=SKIP_NO_SHARED)


def real_rgb() -> list[np.ndarray]:
    return [np.asarray(Image.open(VIEWS / f"{VP}_rgb" / f"{k}.jpg").convert("RGB")) for k in range(36)]


@pytest.mark.parametrize("kind", ["segformer", "upernet", "mask2former"])
def test_hf_segmenter_on_the_36_real_views(tmp_path, kind):
    seg = HfSegmenter(tiny_model(tmp_path / kind, kind), device="cpu", batch_size=4)
    images = real_rgb()
    assert all(im.shape == (480, 640, 3) and im.dtype == np.uint8 for im in images)
    labels = seg(images)
    assert labels.shape == (36, 480, 640) and labels.dtype == np.uint8 and labels.max() < 150
    again = seg(images[5:6])
    assert np.mean(again[0] == labels[5]) > 0.999  # batching and order do not change a view (float ties aside)


def test_missing_or_wrong_model_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="no transformers model at"):
        HfSegmenter(tmp_path / "nowhere")
    import transformers as tf

    cfg = tf.SegformerConfig(num_labels=19, hidden_sizes=[8, 16, 24, 32], depths=[1, 1, 1, 1],
                             num_attention_heads=[1, 1, 1, 1], decoder_hidden_size=16)
    tf.SegformerForSemanticSegmentation(cfg).save_pretrained(tmp_path / "m19")
    tf.SegformerImageProcessor().save_pretrained(tmp_path / "m19")
    with pytest.raises(DataError, match="predicts 19 classes"):
        HfSegmenter(tmp_path / "m19")


def test_real_semantic_renders_map_to_ade20k():
    table = read_table(TABLE)
    l2c = json.loads((VIEWS.parent / "label2color.json").read_text())
    ade = ade20k_index()
    frac = {}
    for k in range(36):
        img = np.asarray(Image.open(VIEWS / VP / f"{k}.png").convert("RGB"))
        labels, unknown = color_render_labels(img, l2c, table)
        assert labels.shape == (480, 640) and unknown < 0.01 * labels.size
        assert set(np.unique(labels)) <= set(ade.values()) | {VOID}
        frac[k] = {c: np.mean(labels == ade[c]) for c in ("floor", "ceiling", "wall")}
    # view k: elevation (k // 12 - 1) * 30 deg: the lowest row sees more floor, the top row more ceiling
    down = np.mean([frac[k]["floor"] for k in range(12)])
    up = np.mean([frac[k]["floor"] for k in range(24, 36)])
    assert down > up
    assert np.mean([frac[k]["ceiling"] for k in range(24, 36)]) > np.mean([frac[k]["ceiling"] for k in range(12)])
    assert np.mean([frac[k]["wall"] for k in range(36)]) > 0.05
