"""The synthetic dataset's parameters and generator version: plain data, so that naming a
dataset (where a store keeps it, whether it is built) loads no renderer."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

GENERATOR_VERSION = "3"  # bump whenever the generated files change


@dataclass(frozen=True)
class SynthParams:
    """Synthetic dataset parameters (config section ``dataset.synthetic``)."""

    scans: int = 1
    seed: int = 0
    width: int = 320  # real Matterport: 1280 x 1024
    height: int = 256
    rooms_min: int = 5
    rooms_max: int = 7
    viewpoint_spacing_m: float = 1.6
    episodes_per_scan: int = 24
    depth_noise: float = 0.0  # relative sigma of z-depth
    depth_holes: float = 0.0  # fraction of depth pixels with no reading
    rgb_noise: float = 0.0  # sigma, 0..255 units
    lighting: float = 0.0  # +- relative exposure change per image

    def realistic(self) -> SynthParams:
        """The same scans with sensor effects like a real capture's (``pipeline synth --realism``):
        0.5 % depth noise, 2 % depth holes, RGB noise of sigma 4, +-10 % exposure."""
        return dataclasses.replace(self, depth_noise=0.005, depth_holes=0.02, rgb_noise=4.0, lighting=0.1)
