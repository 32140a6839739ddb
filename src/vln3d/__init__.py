"""vln3d: a cached, content-addressed per-viewpoint pipeline for 3D semantic VLN (3DSR)."""

__version__ = "0.1.0"
