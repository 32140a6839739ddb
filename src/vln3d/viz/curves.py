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


def navigator_png(metrics: dict[str, Any], path: Path) -> None:
    """Navigator training: IL / RL losses and the evaluation splits' SR and SPL over iterations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = metrics["curve"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    its = [c["iteration"] for c in curve]
    a.plot(its, [c["il"] for c in curve], lw=0.8, label="IL (teacher cross-entropy)")
    if curve and "rl" in curve[0]:
        a.plot(its, [c["rl"] for c in curve], lw=0.8, label="A2C loss")
    a.set_xlabel("iteration")
    a.legend(fontsize=8)
    names = sorted(metrics["final"])
    evals = [c for c in curve if any(f"{n}_sr" in c for n in names)]
    for n in names:
        b.plot([c["iteration"] for c in evals], [c[f"{n}_sr"] for c in evals], marker="o", label=f"{n} SR")
        b.plot([c["iteration"] for c in evals], [c[f"{n}_spl"] for c in evals], marker=".", ls="--",
               label=f"{n} SPL")
    b.set_xlabel("iteration")
    b.set_ylim(0, 1)
    b.legend(fontsize=8)
    fig.suptitle(f"navigator ({metrics.get('visual', '?')} visual input)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
