"""A PNG encoder whose bytes do not depend on the CPU: rows filtered with numpy integer
arithmetic ("Sub", every row), compressed by libdeflate.

Pillow's PNG writer compresses with the zlib-ng it bundles, whose output may differ between
CPUs (zlib-ng picks SIMD match finders at run time and promises identical *decompressed*
data only). libdeflate's match finders are plain C, the same on every x86-64 CPU, and its
version is pinned in requirements.lock. Every PNG reader decodes the result.
"""

from __future__ import annotations

import struct
import zlib

import deflate
import numpy as np

SIGNATURE = b"\x89PNG\r\n\x1a\n"
LEVEL = 6


def _chunk(kind: bytes, data: bytes) -> bytes:
    # CRC-32 is exact arithmetic: any implementation gives the same value.
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of uint8 grey (H, W) / RGB (H, W, 3), or uint16 grey (H, W)."""
    a = np.asarray(image)
    if a.dtype == np.uint8 and a.ndim == 2:
        depth, colour, channels = 8, 0, 1
    elif a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3:
        depth, colour, channels = 8, 2, 3
    elif a.dtype == np.uint16 and a.ndim == 2:
        depth, colour, channels = 16, 0, 1
    else:
        raise ValueError(f"encode_png: need uint8 (H, W) / (H, W, 3) or uint16 (H, W), got {a.dtype} {a.shape}")
    h, w = a.shape[:2]
    if h == 0 or w == 0:
        raise ValueError("encode_png: the image is empty")
    bpp = channels * depth // 8
    raw = np.ascontiguousarray(a.astype(">u2") if depth == 16 else a).view(np.uint8).reshape(h, w * bpp)
    sub = raw.copy()
    sub[:, bpp:] = raw[:, bpp:] - raw[:, :-bpp]  # uint8 wraps modulo 256, as the filter is defined
    rows = np.concatenate([np.ones((h, 1), np.uint8), sub], axis=1)  # filter type 1 (Sub)
    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    idat = deflate.zlib_compress(rows.tobytes(), LEVEL)
    return SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
