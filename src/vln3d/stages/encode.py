"""encode: the pretrained encoder over every viewpoint of a scan -> F_sem in the feature store.

Per scan: ``features`` (N, 16, 2048) float16 (row i = ``index["viewpoints"][i]``, 16 tokens of
the 4 x 4 F_sem, row-major) and ``index``. Read with :class:`vln3d.pipeline.read.FeatureStore`;
``pipeline export features --format hdf5`` writes the layout existing VLN codebases read.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from vln3d.models.configs import EncoderConfig, HeadConfig
from vln3d.models.voxels import GRID_KEYS, grids_of
from vln3d.pipeline import Array, Group, Json, Stage


@dataclass(frozen=True)
class Params:
    batch_size: int = 8
    device: str = field(default="auto", metadata={"key": False})  # auto: CUDA when available
    # auto: spconv on CUDA when installed, else the pure-PyTorch convolutions; spconv on CPU only
    # with threads: 1 (vln3d.models.spconv_backend)
    backend: Literal["auto", "torch", "spconv"] = field(default="auto", metadata={"key": False})
    threads: int = field(default=1, metadata={"key": False})  # 1: bit-reproducible; 0: all cores
    # bf16 autocast and TF32 matmuls (vln3d.devices): they change F_sem, keyed when set
    precision: Literal["fp32", "bf16"] = field(default="fp32", metadata={"key": "non_default"})
    tf32: bool = field(default=False, metadata={"key": "non_default"})


def encode(grid: Mapping, weights: Path, config: dict, p: Params) -> dict[str, object]:
    """F_sem (N, 16, 2048) float16 for the scan's viewpoints, in sorted viewpoint order."""
    import torch
    from safetensors.torch import load_file

    from vln3d.devices import autocast, matmul_precision, resolve_device, torch_threads
    from vln3d.models.pretraining import RegionQueryModel
    from vln3d.models.region_query import tokens
    from vln3d.models.voxels import sparse_batch
    from vln3d.runtime import compute_note

    enc_cfg = EncoderConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in config["encoder"].items()})
    head_cfg = HeadConfig(**config["head"])
    model = RegionQueryModel(enc_cfg, head_cfg)
    model.load_state_dict(load_file(str(weights)))
    device = resolve_device(p.device, "encode.device")
    encoder = model.encoder.to(device).eval()
    ids = sorted(grid)
    grids = grids_of(grid, ids, enc_cfg.grid)
    out = []
    with torch.inference_mode(), torch_threads(p.threads), matmul_precision(p.tf32):
        backend = encoder.use_backend(p.backend, "encode.backend")
        compute_note(device, p.precision, p.tf32, backend=backend)
        for i in range(0, len(ids), p.batch_size):
            chunk = ids[i:i + p.batch_size]
            c, f = sparse_batch([grids[v] for v in chunk], enc_cfg.in_channels)
            with autocast(device, p.precision):
                f_sem = encoder(torch.from_numpy(c).to(device), torch.from_numpy(f).to(device), len(chunk))
            out.append(tokens(f_sem).to("cpu", torch.float16).numpy())
    feats = np.concatenate(out) if out else np.zeros((0, enc_cfg.out_xy**2, enc_cfg.out_channels), np.float16)
    return {"features": feats, "index": {"viewpoints": [v.split("/", 1)[1] for v in ids]}}


STAGE = Stage(
    "encode", encode, version="1", per="scan", params=Params,
    inputs={"grid": Group("voxelize", GRID_KEYS), "weights": "pretrain.weights", "config": "pretrain.config"},
    outputs={"features": Array(np.float16, ndim=3), "index": Json()},
    code=("vln3d.models.encoder", "vln3d.models.sparse_conv", "vln3d.models.spconv_backend", "vln3d.models.voxels",
          "vln3d.models.pretraining"),
    portable=False,  # the encoder runs in torch float32: same-machine deterministic
)
