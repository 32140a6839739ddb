"""Training curves: loss and balanced accuracies over steps."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def training_png(metrics: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = metrics["curve"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    a.plot([c["step"] for c in curve], [c["loss"] for c in curve], lw=0.8)
    a.set_xlabel("step")
    a.set_ylabel("training loss")
    evals = [c for c in curve if "val_matched" in c]
    for name in ("train_paper", "val_paper", "train_matched", "val_matched"):
        b.plot([c["step"] for c in evals], [c[name]["bacc"] for c in evals], marker="o", label=name)
    b.axhline(0.5, color="0.6", ls=":", lw=1)
    b.set_xlabel("step")
    b.set_ylabel("balanced accuracy")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
