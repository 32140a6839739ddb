"""Compiled (numba) kernels for projection and voxelization; single-threaded, exact.

Points are int16 millimetres in the viewpoint frame, so voxel indices come from integer floor
division: no rounding at cell borders, bit-identical on every machine.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def project_view(depth: np.ndarray, labels: np.ndarray, K: np.ndarray, T: np.ndarray, near_raw: int,
                 far_raw: int, stride: int, units_per_m: float, out_xyz: np.ndarray, out_lab: np.ndarray,
                 start: int) -> int:
    """Back-project one depth image (uint16, 0.25 mm) into ``out_*`` from ``start``; returns the
    new end. Pixels with depth outside [near_raw, far_raw] (raw units) are dropped."""
    h, w = depth.shape
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    n = start
    for r in range(0, h, stride):
        yc = (h - (r + 0.5) - cy) / fy
        for c in range(0, w, stride):
            raw = depth[r, c]
            if raw < near_raw or raw > far_raw or raw == 0:
                continue
            z = raw / units_per_m
            xc = (c + 0.5 - cx) / fx * z
            y = yc * z
            # p_cam = (xc, y, -z); X = R p + t, in millimetres
            for a in range(3):
                v = T[a, 0] * xc + T[a, 1] * y - T[a, 2] * z + T[a, 3]
                out_xyz[n, a] = np.int16(np.round(v * 1000.0))
            out_lab[n] = labels[r, c]
            n += 1
    return n


@njit(cache=True)
def voxel_counts(pts: np.ndarray, lab: np.ndarray, vxy: int, vz: int, hxy: int, hz: int, nx: int, nz: int,
                 ncls: int):
    """Per occupied cell, the count of each class. Returns (coords (k, 3) int16, offsets (k+1,)
    int32, classes (m,) uint8, counts (m,) uint32), cells in row-major (x, y, z) order."""
    n = pts.shape[0]
    ncell = nx * nx * nz
    # int16 millimetres take 65536 values: look the cell index up instead of dividing
    # (exact floor division, -1 outside the grid); the tables fit in the L2 cache.
    lut_xy = np.empty(65536, np.int32)
    lut_z = np.empty(65536, np.int32)
    for v in range(65536):
        mm = v - 32768
        ix = (mm + hxy) // vxy
        iz = (mm + hz) // vz
        lut_xy[v] = ix if 0 <= ix < nx else -1
        lut_z[v] = iz if 0 <= iz < nz else -1
    cell = np.empty(n, np.int32)
    per_cell = np.zeros(ncell, np.int32)
    for i in range(n):
        c = -1
        if lab[i] < ncls:
            ix = lut_xy[np.int32(pts[i, 0]) + 32768]
            iy = lut_xy[np.int32(pts[i, 1]) + 32768]
            iz = lut_z[np.int32(pts[i, 2]) + 32768]
            if ix >= 0 and iy >= 0 and iz >= 0:
                c = (ix * nx + iy) * nz + iz
                per_cell[c] += 1
        cell[i] = c
    start = np.zeros(ncell + 1, np.int64)
    k = 0
    for c in range(ncell):
        start[c + 1] = start[c] + per_cell[c]
        if per_cell[c] > 0:
            k += 1
    fill = start[:-1].copy()
    sorted_lab = np.empty(start[ncell], np.uint8)
    for i in range(n):
        c = cell[i]
        if c >= 0:
            sorted_lab[fill[c]] = lab[i]
            fill[c] += 1
    coords = np.empty((k, 3), np.int16)
    offsets = np.zeros(k + 1, np.int32)
    classes = np.empty(start[ncell], np.uint8)
    counts = np.empty(start[ncell], np.uint32)
    tally = np.zeros(256, np.uint32)
    j = 0
    m = 0
    for c in range(ncell):
        if per_cell[c] == 0:
            continue
        for i in range(start[c], start[c + 1]):
            tally[sorted_lab[i]] += 1
        for cls in range(ncls):
            if tally[cls] > 0:
                classes[m] = cls
                counts[m] = tally[cls]
                tally[cls] = 0
                m += 1
        coords[j, 0] = c // (nx * nz)
        coords[j, 1] = (c // nz) % nx
        coords[j, 2] = c % nz
        j += 1
        offsets[j] = m
    return coords, offsets, classes[:m].copy(), counts[:m].copy()
