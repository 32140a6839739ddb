"""What the study scripts share: run one stage of a config (with --set overrides) through the
pipeline on a store, read a unit's metrics back, and the common command-line options."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from vln3d.atomic import publishing_dir
from vln3d.config import apply_overrides, load_config
from vln3d.pipeline import Engine, run
from vln3d.pipeline.read import outputs, unit_record

ROOT = Path(__file__).resolve().parents[1]
#: the instruction set of torch's kernels behind every committed result in docs/results (a 2-core
#: AMD EPYC without AVX-512); the learned models' training gives those bytes back on another CPU
#: only with torch's two kernel families capped at it, the navigator's not even then
#: (docs/engine.md, "Float stages on another CPU")
RECORDED_ISA = "AVX2"
CAPS = "ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2"


def engine(config: str, overrides: list[str], store: Path, manifests: Path) -> Engine:
    """An engine for ``configs/<config>`` plus overrides, on ``store`` with its own manifests."""
    cfg = apply_overrides(load_config(str(ROOT / "configs" / config)), overrides)
    return Engine.from_config(cfg, store=str(store), manifests=str(manifests))


def run_stage(name: str, eng: Engine, stage: str) -> dict:
    """Bring ``stage`` up to date (cached units are read back) and return its metrics."""
    report = run(eng, stages=[stage])
    if report.failures:
        raise SystemExit(f"{name}: {report.failures}")
    return metrics(eng, stage)


def metrics(eng: Engine, stage: str) -> dict:
    """The ``metrics`` output of a per-all stage's unit, from the engine's manifests."""
    return outputs(eng, f"{stage}@*")["metrics"]


def unit_seconds(eng: Engine, stage: str) -> float:
    """How long the per-all unit took when it was computed (from its run record, so a cached
    rerun of the study reports the same figure)."""
    _, rec = unit_record(eng, f"{stage}@*")
    return round(float(rec["timing"]["seconds"]), 1)


def learned_segmenter(store: Path) -> Path:
    """The learned segmenter of configs/segmenter.yaml (trained if its unit is not cached: about
    45 minutes here), exported once per unit key to ``<store>/models/segmenter-<key12>``, the
    folder ``segment.segmenter: hf`` loads."""
    from vln3d.models.seg_training import export_pretrained

    eng = engine("segmenter.yaml", [], store, ROOT / "manifests" / "segmenter")
    run_stage("segmenter", eng, "train_segmenter")
    _, rec = unit_record(eng, "train_segmenter@*")
    folder = store / "models" / f"segmenter-{rec['key'].split(':')[1][:12]}"
    if not (folder / "config.json").is_file():
        out = outputs(eng, "train_segmenter@*")
        # a study beside this one (sharing the unit) never reads the folder half written, and of
        # two exports of one unit the first to land stays
        with publishing_dir(folder) as part:
            export_pretrained(out["config"], Path(out["weights"]), part)
        if not (folder / "config.json").is_file():
            raise SystemExit(f"{folder}: a segmenter folder without config.json is in the way "
                             "(an export cut off by an older version): remove it and rerun")
    return folder


def learned_labels(store: Path) -> list[str]:
    """The overrides that make a config's segment stage run the learned segmenter."""
    return ["segment.segmenter=hf", f"segment.model_dir={learned_segmenter(store)}"]


def parser(doc: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc.split("\n", 1)[0])
    ap.add_argument("--store", type=Path, default=ROOT / "store")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    return ap


def kernel_note(isa: str, cpu_flags: str, env: dict[str, str]) -> str | None:
    """One line for a study to print when this machine's torch kernels are not the ones the
    committed results were computed with (``isa``: torch's dispatched ISA, ``cpu_flags`` as a
    run record names them): its training curves will part from the committed ones in the last
    digits, then further. None when they are the same."""
    onednn = env.get("ONEDNN_MAX_CPU_ISA") or env.get("DNNL_MAX_CPU_ISA")
    wide = "avx512f" in cpu_flags.split() and (onednn or "").upper() != RECORDED_ISA
    if isa == RECORDED_ISA and not wide:
        return None
    if isa not in (RECORDED_ISA, "AVX512"):
        return (f"note: torch runs {isa} kernels here, not {RECORDED_ISA} as for the committed results "
                "(docs/results): float training will not give their bytes on this CPU")
    parts = ([f"ATen {isa}"] if isa != RECORDED_ISA else []) + (["oneDNN AVX-512"] if wide else [])
    what = " and ".join(parts)
    return (f"note: torch runs {what} kernels here; the committed results (docs/results) were computed with "
            f"{RECORDED_ISA}: run with {CAPS} for the learned models' bytes (segmenter, backbone, "
            "pretrain; the navigator's runs differ on another CPU even so: docs/engine.md)")


def print_kernel_note() -> None:
    """:func:`kernel_note` for this machine and process, to stderr, if there is one."""
    import torch

    from vln3d.cpuinfo import cpu_environment

    note = kernel_note(str(torch.backends.cpu.get_cpu_capability()), cpu_environment()["cpu_flags"], dict(os.environ))
    if note:
        print(note, file=sys.stderr)
