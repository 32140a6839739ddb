"""ResNet backbones for the RGB view features, in plain PyTorch with torchvision's parameter
names, so a torchvision checkpoint (e.g. ``resnet152-394f9c45.pth``) loads as it is.

torchvision itself is not a dependency: its PyPI wheels are built against a newer CUDA torch and
do not import beside the CPU torch this project installs. Architecture: torchvision's v1.5
(stride on the 3 x 3 convolution of a bottleneck). Weights always come from a local file;
nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from vln3d.errors import SourceError

DEPTHS = {"resnet18": ("basic", (2, 2, 2, 2)), "resnet34": ("basic", (3, 4, 6, 3)),
          "resnet50": ("bottleneck", (3, 4, 6, 3)), "resnet101": ("bottleneck", (3, 4, 23, 3)),
          "resnet152": ("bottleneck", (3, 8, 36, 3))}
MEAN = (0.485, 0.456, 0.406)  # ImageNet normalisation, as torchvision's weights expect
STD = (0.229, 0.224, 0.225)


class Basic(nn.Module):
    expansion = 1

    def __init__(self, cin: int, width: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, width, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.downsample = _down(cin, width, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + (x if self.downsample is None else self.downsample(x)))


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, width * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(width * 4)
        self.downsample = _down(cin, width * 4, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        y = torch.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return torch.relu(y + (x if self.downsample is None else self.downsample(x)))


def _down(cin: int, cout: int, stride: int) -> nn.Module | None:
    if stride == 1 and cin == cout:
        return None
    return nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))


class ResNet(nn.Module):
    """``forward`` returns the globally pooled feature (B, 512 * expansion): 2048 for ResNet-152."""

    def __init__(self, name: str) -> None:
        super().__init__()
        if name not in DEPTHS:
            raise ValueError(f"backbone {name!r} is not one of {sorted(DEPTHS)}")
        kind, depths = DEPTHS[name]
        block = Basic if kind == "basic" else Bottleneck
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = 64
        for i, n in enumerate(depths):
            width = 64 * 2**i
            blocks = []
            for j in range(n):
                blocks.append(block(cin, width, 2 if (j == 0 and i > 0) else 1))
                cin = width * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
        self.dim = cin
        self.fc = nn.Linear(cin, 1000)  # kept so that classification checkpoints load unchanged

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(torch.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return x.mean((2, 3))


def write_random_checkpoint(name: str, seed: int, out: Path) -> int:
    """A randomly initialised ``name`` (torch seed ``seed``) as safetensors at ``out`` (tests, smoke
    runs; real runs use torchvision's ImageNet weights); returns its feature width. A ValueError
    names an unknown architecture."""
    from safetensors.torch import save_file

    from vln3d.atomic import replacing

    torch.manual_seed(seed)
    model = ResNet(name)
    with replacing(Path(out)) as tmp:
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp))
    return model.dim


def load_backbone(name: str, weights: str | Path) -> ResNet:
    """``name`` (resnet18 ... resnet152) with the weights of a local ``.pth`` / ``.safetensors``
    file (a torchvision checkpoint or one this module saved), in eval mode."""
    path = Path(weights)
    if not str(weights) or not path.is_file():
        raise SourceError(f"backbone weights {str(weights)!r} is not a file: give the local path of a {name} "
                          "checkpoint (torchvision's .pth or a .safetensors); nothing is downloaded")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    else:
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    model = ResNet(name)
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise SourceError(f"{path}: not a {name} checkpoint ({str(e).splitlines()[0]})") from None
    return model.eval()


def view_features(model: ResNet, views: np.ndarray, size: int, batch: int = 12, device: torch.device | None = None,
                  precision: str = "fp32") -> np.ndarray:
    """(V, H, W, 3) uint8 views -> (V, model.dim) float32 pooled features; each view resized to
    ``size`` x ``size`` (0 = as it is) and ImageNet-normalised; on ``device`` (the model is moved
    there; the CPU when None), ``precision`` bf16: the network under autocast."""
    from vln3d.devices import autocast, to_device

    dev = device or torch.device("cpu")
    model.to(dev)
    mean = torch.tensor(MEAN, device=dev).view(1, 3, 1, 1)
    std = torch.tensor(STD, device=dev).view(1, 3, 1, 1)
    out = []
    with torch.inference_mode():
        for i in range(0, len(views), batch):
            x = to_device(np.ascontiguousarray(views[i:i + batch]), dev).permute(0, 3, 1, 2).float() / 255.0
            if size:
                x = nn.functional.interpolate(x, size=(size, size), mode="bilinear", align_corners=False,
                                              antialias=True)
            with autocast(dev, precision):
                f = model((x - mean) / std)
            out.append(f.float().cpu().numpy())
    return np.concatenate(out).astype(np.float32)
