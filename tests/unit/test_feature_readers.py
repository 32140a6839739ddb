"""F_sem exported for the field's readers: a DUET-style and a HAMT-style image-feature loader,
written as their code reads (``f[f"{scan}_{viewpoint}"][...][:, :image_feat_size]`` as float32,
then ``feature[ix]`` for each of the 36 views), take ``--layout views`` unchanged; the token to
view assignment is the one documented in vln3d.data.token_views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vln3d.cli import main
from vln3d.data.token_views import HFOV_DEG, as_views, cell_headings, pooled, view_weights
from vln3d.pipeline import run

h5py = pytest.importorskip("h5py")


class DuetStyleDB:
    """As VLN-DUET's ``ImageFeaturesDB``: one HDF5, a key per viewpoint, the first feat_size channels."""

    def __init__(self, path: Path, feat_size: int) -> None:
        self.path, self.feat_size, self._cache = path, feat_size, {}

    def get_image_feature(self, scan: str, viewpoint: str) -> np.ndarray:
        key = f"{scan}_{viewpoint}"
        if key not in self._cache:
            with h5py.File(self.path, "r") as f:
                self._cache[key] = f[key][...][:, :self.feat_size].astype(np.float32)
        return self._cache[key]


def hamt_style_views(path: Path, scan: str, viewpoint: str, feat_size: int) -> list[np.ndarray]:
    """As VLN-HAMT's env: the viewpoint's features, then one row per discretised view ix in 0..35,
    with the per-dataset attributes its own feature script writes."""
    with h5py.File(path, "r") as f:
        d = f[f"{scan}_{viewpoint}"]
        assert {"image_w", "image_h", "vfov"} <= set(d.attrs)
        ft = d[...][:, :feat_size].astype(np.float32)
    return [ft[ix] for ix in range(36)]


def test_each_view_averages_the_cells_inside_its_field_of_view():
    w = view_weights(16, 8.0)
    assert w.shape == (36, 16) and np.allclose(w.sum(1), 1.0) and round(HFOV_DEG, 1) == 75.2
    assert np.array_equal(w[:12], w[12:24]) and np.array_equal(w[:12], w[24:])  # no elevation axis
    cells = cell_headings(16, 8.0)
    # view 0 faces world +y: the two cells straight ahead (x = -2 and +2 m, y = +6 m), at -/+18.4 deg
    assert list(np.flatnonzero(w[0])) == [7, 11] and np.allclose(sorted(cells[[7, 11]]), [18.43, 341.57], atol=0.01)
    # view 3 faces +x (heading 90): the cells at y = -2 and +2 m, x = +6 m
    assert list(np.flatnonzero(w[3])) == [13, 14]
    # every cell is seen, from two headings; each view sees 2 or 3 cells
    assert set((w[:12] > 0).sum(0)) == {2} and set((w[:12] > 0).sum(1)) == {2, 3}
    one_hot = np.eye(16, dtype=np.float16)
    assert np.allclose(as_views(one_hot)[0], np.where(np.isin(np.arange(16), [7, 11]), 0.5, 0.0))
    assert pooled(one_hot).shape == (1, 16) and np.allclose(pooled(one_hot), 1 / 16)


def test_duet_and_hamt_style_readers_take_the_views_layout_unchanged(make_engine, tmp_path, capsys):
    eng = make_engine(ref="engine_stages:EXPORT_PIPELINE", sections={"encode": {"channels": 2048}})
    assert run(eng, progress=False).ok
    flags = ["--pipeline", "engine_stages:EXPORT_PIPELINE", "--store", str(eng.store_root), "--manifests",
             str(eng.manifests_root), "--data-root", str(tmp_path / "data"), "--set", "encode.channels=2048"]
    views, tokens, pool = tmp_path / "views.h5", tmp_path / "tokens.h5", tmp_path / "pooled.h5"
    assert main(["export", "features", "--layout", "views", "--out", str(views), *flags]) == 0
    assert "(36, 2048) float16, the 36 views" in capsys.readouterr().out
    assert main(["export", "features", "--out", str(tokens), *flags]) == 0
    assert main(["export", "features", "--layout", "pooled", "--out", str(pool), *flags]) == 0
    assert main(["export", "rgb", "--layout", "views", "--out", str(tmp_path / "x"), *flags]) == 2
    assert "--layout is for export features" in capsys.readouterr().err
    duet = DuetStyleDB(views, feat_size=2048)
    with h5py.File(tokens, "r") as t, h5py.File(views, "r") as v, h5py.File(pool, "r") as p:
        assert v.attrs["rows"] == "views" and v.attrs["tokens"] == 36 and p.attrs["rows"] == "pooled"
        keys = sorted(t.keys())
        assert keys == sorted(v.keys()) == sorted(p.keys()) and len(keys) == 8
        for key in keys:
            scan, vp = key.split("_", 1)
            cells = t[key][...]
            feature = duet.get_image_feature(scan, vp)
            assert feature.shape == (36, 2048) and feature.dtype == np.float32
            expect = as_views(cells, 8.0).astype(np.float32)
            assert all(np.array_equal(feature[ix], expect[ix]) for ix in range(36))
            rows = hamt_style_views(views, scan, vp, feat_size=2048)
            assert len(rows) == 36 and all(r.shape == (2048,) for r in rows)
            assert np.allclose(p[key][...].astype(np.float32), cells.astype(np.float32).mean(0, keepdims=True),
                               atol=1e-3)
    # the tokens layout is still refused by such a reader's view indexing, as its attributes say
    with h5py.File(tokens, "r") as t, pytest.raises(IndexError):
        t[keys[0]][...][:, :2048].astype(np.float32)[20]
