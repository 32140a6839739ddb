"""Training curves: pretraining's loss and balanced accuracies, the navigator's losses and SR / SPL.

Each caption says what its run's numbers show: pretraining's held-out accuracy with its 95 %
interval against chance (and the baselines', when the run scored them); a run much shorter than
the paper's is named as such.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

SHORT_RUN = 1000  # fewer steps / iterations than this: a pipeline check, and the caption says so


def _caption(fig: Any, text: str) -> None:
    fig.text(0.01, 0.01, text, fontsize=8, wrap=True)


# the baselines (vln3d.models.baselines) a pretraining picture shows, by their names in the metrics
BASELINES = {"volume_rule": "box-size rule", "histogram_mlp": "MLP on the class histogram"}


def _baseline(metrics: dict[str, Any], name: str) -> float | None:
    """A baseline's balanced accuracy on the held-out paper-style queries, when the run scored it."""
    value = metrics.get("baselines", {}).get("val_paper", {}).get(name, {}).get("bacc")
    return value if isinstance(value, float) else None


def interval95(bacc: float, n: int) -> float:
    """Half-width of a 95 % normal-approximation interval of a balanced accuracy over ``n`` queries
    (as if a plain accuracy: about right when positives and negatives are near even)."""
    return 1.96 * (bacc * (1 - bacc) / n) ** 0.5 if n > 0 else float("nan")


def pretrain_caption(metrics: dict[str, Any]) -> str:
    """What the run shows, from its numbers: the held-out paper-style queries' last balanced
    accuracy with its interval against chance (and the baselines', when scored)."""
    curve = metrics.get("curve", [])
    steps = curve[-1]["step"] if curve else 0
    held = metrics.get("final", {}).get("val_paper", {})
    b, n = held.get("bacc"), int(held.get("n", 0) or 0)
    parts = [f"{steps} steps" + (" (a CPU demo; configs/paper.yaml trains for real)" if steps < SHORT_RUN else "")
             + f", {metrics.get('val_viewpoints', '?')} held-out viewpoints."]
    if isinstance(b, float) and n:
        w = interval95(b, n)
        verdict = ("above chance" if b - w > 0.5 else "not distinguishable from chance")
        parts.append(f"Held-out paper-style queries: balanced accuracy {b:.3f} +- {w:.3f} (95 %, n = {n}), {verdict}.")
    rule, mlp = _baseline(metrics, "volume_rule"), _baseline(metrics, "histogram_mlp")
    if rule is not None and mlp is not None:
        parts.append(f"Without 3D on the same queries: the {BASELINES['volume_rule']} {rule:.3f}, the "
                     f"{BASELINES['histogram_mlp']} (trained to convergence) {mlp:.3f}.")
    parts.append("paper: boxes sampled as in 3DSR (box size and class frequency help); matched: positives and "
                 "negatives of each class matched in size and height, so only where things are answers them.")
    return " ".join(parts)


def training_png(metrics: dict[str, Any], path: Path) -> None:
    """Pretraining: the loss per step and the balanced accuracy of the four query sets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = metrics["curve"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5.0), dpi=100)
    a.plot([c["step"] for c in curve], [c["loss"] for c in curve], lw=0.8, label="region-query loss")
    a.set_xlabel("step")
    a.set_ylabel("training loss (region-query cross-entropy)")
    a.set_title("pretraining loss", fontsize=10)
    a.legend(fontsize=8)
    evals = [c for c in curve if "val_matched" in c]
    for name in ("train_paper", "val_paper", "train_matched", "val_matched"):
        b.plot([c["step"] for c in evals], [c[name]["bacc"] for c in evals], marker="o", label=name)
    b.axhline(0.5, color="0.6", ls=":", lw=1, label="chance (0.5)")
    for name, colour in (("volume_rule", "tab:olive"), ("histogram_mlp", "tab:gray")):
        held = _baseline(metrics, name)
        if held is not None:
            b.axhline(held, color=colour, ls="--", lw=1, label=f"{BASELINES[name]} (val_paper)")
    b.set_xlabel("step")
    b.set_ylabel("balanced accuracy")
    b.set_title("region queries answered (train / held-out viewpoints)", fontsize=10)
    b.legend(fontsize=7)
    _caption(fig, pretrain_caption(metrics))
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def navigator_png(metrics: dict[str, Any], path: Path) -> None:
    """Navigator training: IL / RL losses and the evaluation splits' SR and SPL over iterations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = metrics["curve"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.4), dpi=100)
    its = [c["iteration"] for c in curve]
    lines = a.plot(its, [c["il"] for c in curve], lw=0.8, color="tab:blue", label="IL (teacher cross-entropy)")
    a.set_xlabel("iteration")
    a.set_ylabel("IL loss (nats per decision)")
    if curve and "rl" in curve[0]:
        r = a.twinx()
        lines += r.plot(its, [c["rl"] for c in curve], lw=0.8, color="tab:orange", label="A2C loss (right axis)")
        r.set_ylabel("A2C loss (policy + value)")
    a.legend(lines, [ln.get_label() for ln in lines], fontsize=8)
    a.set_title("training losses", fontsize=10)
    names = sorted(metrics["final"])
    evals = [c for c in curve if any(f"{n}_sr" in c for n in names)]
    colours = dict(zip(names, ("tab:green", "tab:purple", "tab:brown", "tab:pink"), strict=False))
    for n in names:
        b.plot([c["iteration"] for c in evals], [c[f"{n}_sr"] for c in evals], marker="o", color=colours.get(n),
               label=f"{n} SR")
        b.plot([c["iteration"] for c in evals], [c[f"{n}_spl"] for c in evals], marker=".", ls="--",
               color=colours.get(n), label=f"{n} SPL")
    b.set_xlabel("iteration")
    b.set_ylabel("success rate / SPL (fraction)")
    b.set_ylim(0, 1)
    b.set_title("greedy evaluation", fontsize=10)
    b.legend(fontsize=8)
    fig.suptitle(f"navigator ({metrics.get('visual', '?')} visual input)")
    n_it = its[-1] if its else 0
    note = (f"A {n_it}-iteration run: a pipeline check (demo / smoke config), far too short to learn; SR may "
            "fall to 0, and the A2C loss grows with the returns it sees."
            if n_it < SHORT_RUN else f"{n_it} iterations.")
    if metrics.get("empty_splits"):
        note += f" Not evaluated (no episodes in this dataset): {', '.join(metrics['empty_splits'])}."
    _caption(fig, note)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    plt.close(fig)
