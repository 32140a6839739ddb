"""Matterport3D and R2R readers, the navigation graph, and synthetic scans in the same layout."""
