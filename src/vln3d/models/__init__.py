"""Models and compiled kernels: segmenters, voxel kernels, encoders, navigators."""
