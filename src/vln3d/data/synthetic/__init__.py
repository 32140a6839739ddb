"""Procedural houses rendered into the exact Matterport3D on-disk layout.

World frame: metres, z up, floor at z = 0. See :func:`vln3d.data.synthetic.generate.generate`.
"""
