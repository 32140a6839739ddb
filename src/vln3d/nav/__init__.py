"""Vision-and-language navigation on the connectivity graphs: environment, metrics, navigator."""
