"""Orchestrators above the pipeline: runs of several configs joined into one result (ablate)."""
