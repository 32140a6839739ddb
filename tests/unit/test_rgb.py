"""RGB view features: the 36 discretised views, the ResNet backbones, the R2R feature TSV."""

from __future__ import annotations

import base64
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from vln3d.data.geometry import pixel_rays_cam
from vln3d.data.rgb_tsv import Row, read_tsv, write_tsv
from vln3d.data.synthetic import rig
from vln3d.errors import DataError, SourceError
from vln3d.models.resnet import ResNet, load_backbone, view_features
from vln3d.models.views import render_views, view_angle_features, view_rays


def _colour(d: np.ndarray) -> np.ndarray:
    return np.clip((d + 1) / 2 * 255, 0, 255).astype(np.uint8)


def test_views_resampled_from_the_18_images_match_the_scene() -> None:
    """A scene whose colour is the ray direction: every resampled view must show its own rays,
    so heading, elevation, image origin and camera choice are all checked."""
    w, h = 160, 128
    poses = rig.rig(np.zeros(3), 0.3)
    imgs, ks, ts = [], [], []
    for cam in range(3):
        for yaw in range(6):
            k, t = rig.intrinsics(cam, w, h), poses[cam, yaw]
            rays = pixel_rays_cam(k, w, h) @ t[:3, :3].T
            imgs.append(_colour(rays / np.linalg.norm(rays, axis=-1, keepdims=True)))
            ks.append(k)
            ts.append(t)
    views = render_views(np.stack(imgs), np.stack(ks), np.stack(ts), 80, 60)
    assert views.shape == (36, 60, 80, 3)
    for ix in (0, 5, 12, 19, 30):
        err = np.abs(views[ix].astype(int) - _colour(view_rays(ix, 80, 60)).astype(int))
        assert err.max() <= 3, ix
    centre = view_rays(12, 80, 60)[30, 40]  # view 12: heading 0, elevation 0 -> world +y
    np.testing.assert_allclose(centre, [0, 1, 0], atol=0.02)
    up = view_rays(24, 80, 60)[30, 40]  # view 24: elevation +30 degrees
    assert up[2] == pytest.approx(math.sin(math.radians(30)), abs=0.02)


def test_view_angle_features_are_relative_to_the_agent() -> None:
    f = view_angle_features(np.array([0.0, math.pi / 2]))
    assert f.shape == (2, 36, 128)
    np.testing.assert_allclose(f[0, 12, :4], [0, 1, 0, 1], atol=1e-6)  # dead ahead, level
    np.testing.assert_allclose(f[1, 15, :4], [0, 1, 0, 1], atol=1e-6)  # view 15 faces 90 degrees
    np.testing.assert_allclose(f[0, 3, :4], [1, 0, -0.5, math.cos(math.radians(30))], atol=1e-6)


def test_resnets_have_torchvisions_parameters() -> None:
    # torchvision's published parameter counts; names and shapes follow its state dicts
    assert sum(p.numel() for p in ResNet("resnet18").parameters()) == 11_689_512
    assert sum(p.numel() for p in ResNet("resnet152").parameters()) == 60_192_808
    keys = ResNet("resnet50").state_dict()
    assert keys["layer2.0.downsample.0.weight"].shape == (512, 256, 1, 1) and "fc.weight" in keys
    with pytest.raises(ValueError, match="resnet7"):
        ResNet("resnet7")


def test_backbone_loads_from_a_local_file_only(tmp_path: Path) -> None:
    from safetensors.torch import save_file

    with pytest.raises(SourceError, match="nothing is downloaded"):
        load_backbone("resnet18", tmp_path / "missing.pth")
    torch.manual_seed(0)
    ref = ResNet("resnet18").eval()
    torch.save(ref.state_dict(), tmp_path / "r18.pth")
    save_file(ref.state_dict(), str(tmp_path / "r18.safetensors"))
    views = np.random.default_rng(0).integers(0, 255, (3, 40, 48, 3), dtype=np.uint8)
    a = view_features(load_backbone("resnet18", tmp_path / "r18.pth"), views, 32)
    b = view_features(load_backbone("resnet18", tmp_path / "r18.safetensors"), views, 32, batch=2)
    assert a.shape == (3, 512) and a.dtype == np.float32
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    with pytest.raises(SourceError, match="not a resnet50 checkpoint"):
        load_backbone("resnet50", tmp_path / "r18.pth")


def _rows(n: int, dim: int = 8) -> list[Row]:
    rng = np.random.default_rng(1)
    return [Row("scanA" if i < 2 else "scanB", f"{i:032x}", 640, 480, 60,
                rng.standard_normal((36, dim)).astype(np.float32)) for i in range(n)]


def test_tsv_round_trip_is_exact(tmp_path: Path) -> None:
    rows = _rows(3)
    assert write_tsv(rows, tmp_path / "a.tsv") == 3
    raw = (tmp_path / "a.tsv").read_bytes()
    assert raw.count(b"\r\n") == 3 and raw.split(b"\t")[:5] == [b"scanA", f"{0:032x}".encode(), b"640", b"480",
                                                                 b"60"]
    back = list(read_tsv(tmp_path / "a.tsv", dim=8))
    assert [(r.scan, r.viewpoint) for r in back] == [(r.scan, r.viewpoint) for r in rows]
    for r, s in zip(rows, back, strict=True):
        assert r.features.tobytes() == s.features.tobytes()
    write_tsv(back, tmp_path / "b.tsv")
    assert (tmp_path / "b.tsv").read_bytes() == raw
    assert [r.viewpoint for r in read_tsv(tmp_path / "a.tsv", dim=8, scan="scanB")] == [f"{2:032x}"]


@pytest.mark.parametrize("edit, message", [
    (lambda f: f[:5], "5 fields, expected 6"),
    (lambda f: [*f[:5], f[5][:-8] + "!!!!!!!!"], "not valid base64"),
    (lambda f: [*f[:5], base64.b64encode(b"\0" * 64).decode()], "decode to 64 bytes, expected 1,152"),
    (lambda f: [*f[:2], "wide", *f[3:]], "are not numbers"),
])
def test_tsv_errors_name_the_line(tmp_path: Path, edit, message: str) -> None:
    write_tsv(_rows(3), tmp_path / "a.tsv")
    lines = (tmp_path / "a.tsv").read_text().split("\n")
    lines[1] = "\t".join(edit(lines[1].rstrip("\r").split("\t"))) + "\r"
    (tmp_path / "a.tsv").write_text("\n".join(lines))
    with pytest.raises(DataError, match=f"a.tsv line 2: .*{message}"):
        list(read_tsv(tmp_path / "a.tsv", dim=8))


def test_tsv_duplicate_viewpoints_are_an_error(tmp_path: Path) -> None:
    rows = _rows(2)
    write_tsv([*rows, rows[0]], tmp_path / "a.tsv")
    with pytest.raises(DataError, match=f"line 3: duplicate viewpoint scanA/{0:032x} \\(first on line 1\\)"):
        list(read_tsv(tmp_path / "a.tsv", dim=8))


def test_tsv_non_finite_features_are_an_error(tmp_path: Path) -> None:
    rows = _rows(2)
    rows[1].features[3, 5] = np.nan
    write_tsv(rows, tmp_path / "a.tsv")
    with pytest.raises(DataError, match=f"a.tsv line 2: features of scanA/{1:032x} contain NaN or inf"):
        list(read_tsv(tmp_path / "a.tsv", dim=8))
