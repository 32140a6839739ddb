"""`pipeline export`: artifacts in the formats other codebases read.

An export writes the units that are FRESH for the command's config in its store, and only when
the manifests name that same run (:func:`vln3d.pipeline.read.stage_records`); it says which
run it wrote. ``--format`` is honoured or refused, never ignored.
"""

from __future__ import annotations

import argparse
import shlex
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vln3d.atomic import publishing_dir, replacing, write_bytes
from vln3d.cli.args import command, command_flags, common, plural
from vln3d.cli.common import engine_of
from vln3d.errors import Vln3dError

if TYPE_CHECKING:  # each function imports what it uses: `pipeline --help` loads none of it
    from vln3d.pipeline.engine import Engine
    from vln3d.pipeline.read import FeatureStore

# what -> (formats it can be written in, the default)
FORMATS = {"features": (("hdf5",), "hdf5"), "rgb": (("tsv", "hdf5"), "tsv"),
           "trajectories": (("json",), "json"), "navigator": (("safetensors",), "safetensors"),
           "segmenter": (("transformers",), "transformers"), "backbone": (("safetensors",), "safetensors")}
RGB_HINT = ("rgb_features is a stage of the RGB pipeline and needs a backbone checkpoint (docs/rgb.md; "
            "`pipeline init-backbone --out B.safetensors` writes a random one for trying it)")


def _format(args: argparse.Namespace) -> str:
    allowed, default = FORMATS[args.what]
    fmt = args.format or default
    if fmt not in allowed:
        raise Vln3dError(f"--format {fmt}: export {args.what} writes {' or '.join(allowed)}")
    if args.split is not None and args.what != "trajectories":
        raise Vln3dError(f"--split is for export trajectories, not export {args.what}")
    if args.layout is not None and args.what != "features":
        raise Vln3dError(f"--layout is for export features (F_sem's rows), not export {args.what}")
    return fmt


def export(args: argparse.Namespace, engine: Engine) -> int:
    """Check the flags, then write the export and say which run it came from."""
    from vln3d.pipeline.read import FeatureStore, stage_records

    fmt = _format(args)
    flags = command_flags(args)
    if (args.draw is not None or args.png is not None) and (args.what != "trajectories" or args.png is None
                                                            or args.draw is None):
        raise Vln3dError("--draw INSTR_ID and --png FILE go together, with export trajectories")
    if args.what in ("trajectories", "navigator"):
        return _export_navigator(engine, args, flags)
    if args.what == "segmenter":
        return _export_segmenter(engine, args, flags)
    if args.what == "backbone":
        return _export_backbone(engine, args, flags)
    if fmt == "hdf5":
        try:
            import h5py  # noqa: F401
        except ImportError:
            raise Vln3dError("exporting HDF5 needs h5py: pip install 'vln3d[hdf5]'") from None
    stage = "rgb_features" if args.what == "rgb" else "encode"
    if stage not in engine.pipeline.by_name:  # the manifests may still hold its units: a hint for the run
        flags = f" --pipeline vln3d.stages:rgb_pipeline --set rgb_extract.weights=<backbone>{flags}"
    try:
        records, which = stage_records(engine, stage, flags)
    except Vln3dError as e:
        raise Vln3dError(f"{e}{'; ' + RGB_HINT if stage not in engine.pipeline.by_name else ''}") from None
    store = FeatureStore.from_records(engine.objects, records)
    if args.what == "rgb" and fmt == "tsv":
        n = export_rgb_tsv(store, args.out)
        layout = "R2R feature TSV: scanId, viewpointId, image_w, image_h, vfov, base64 float32 (36, D)"
    else:
        rows = (args.layout or "tokens") if args.what == "features" else "views"
        extent = getattr(engine.params.get("voxelize"), "half_extent_xy", 8.0)
        n = export_hdf5(store, args.out, stage, records, rows=rows, extent_m=extent)
        layout = ("HDF5, one dataset per '<scan>_<viewpoint>': " +
                  ("(36, D) float32, the 36 views in the simulator's order" if args.what == "rgb" else
                   FEATURE_ROWS[rows]))
    print(f"wrote {plural(n, 'viewpoint')} ({plural(len(store.scans), 'scan')}) to {args.out}: {layout}\nfrom {which}")
    return 0


def _export_navigator(engine: Engine, args: argparse.Namespace, flags: str) -> int:
    import orjson

    from vln3d.pipeline.read import stage_records
    from vln3d.stages.datasets import r2r_dir
    from vln3d.store.codecs import load_artifact

    # trajectories: evaluate_navigator's (any split, the leaderboard's test included) where the
    # pipeline has that step and it has run; else those train_navigator made of its eval_splits
    stage = "train_navigator"
    if args.what == "trajectories" and "evaluate_navigator" in engine.pipeline.by_name:
        stage = "evaluate_navigator"
    records, which = stage_records(engine, stage, flags)
    (rec,) = records.values()
    where = f"{which}, key {rec['key'][:19]}..."
    if args.what == "navigator":
        data = Path(load_artifact(engine.objects, rec["outputs"]["weights"])).read_bytes()
        write_bytes(args.out, data, durable=False)
        print(f"wrote the navigator's weights to {args.out} from {where} "
              f"(use: --set train_navigator.init_weights={args.out})")
        return 0
    trajs = load_artifact(engine.objects, rec["outputs"]["trajectories"])
    if args.split not in trajs:
        if args.split is None:
            raise Vln3dError(f"export trajectories needs --split (one of {sorted(trajs)})")
        hint = (" (add it to evaluate_navigator.splits, and to encode_instructions.splits)"
                if stage == "evaluate_navigator" else "")
        raise Vln3dError(f"--split {args.split!r}: the navigator was evaluated on {sorted(trajs)}{hint}")
    write_bytes(args.out, orjson.dumps(trajs[args.split]), durable=False)
    scored = load_artifact(engine.objects, rec["outputs"]["metrics"]).get("splits", {}).get(args.split, {})
    if scored.get("scored") is False:  # a split without goals
        print(f"wrote {len(trajs[args.split])} trajectories ({args.split}) to {args.out} from {where}: the R2R "
              "leaderboard's submission format; this split has no goals here, the leaderboard scores it")
        return 0
    conn = getattr(engine.dataset_params, "connectivity_dir", "") or engine.root / "connectivity"
    data = [f"--r2r-dir {shlex.quote(str(r2r_dir(engine.dataset_params, engine.root)))}",
            f"--connectivity-dir {shlex.quote(str(conn))}"]
    if args.draw is not None:  # score and draw, as `pipeline evaluate` does it
        from vln3d.cli.nav import cmd_evaluate

        print(f"wrote {len(trajs[args.split])} trajectories ({args.split}) to {args.out} from {where}")
        return cmd_evaluate(argparse.Namespace(
            split=args.split, trajectories=args.out, r2r_dir=Path(r2r_dir(engine.dataset_params, engine.root)),
            connectivity_dir=Path(conn), allow_missing=False, per_instruction=None, json=False, draw=args.draw,
            png=args.png, data_root=Path(engine.root)))
    print(f"wrote {len(trajs[args.split])} trajectories ({args.split}) to {args.out} from {where}; score them with\n"
          f"  pipeline evaluate --split {args.split} --trajectories {shlex.quote(str(args.out))} {' '.join(data)}\n"
          f"and draw one on its floor plan with: ... --draw best --png episode.png "
          f"--data-root {shlex.quote(str(engine.root))}")
    return 0


def _export_segmenter(engine: Engine, args: argparse.Namespace, flags: str) -> int:
    """train_segmenter's model as a ``save_pretrained`` folder (what ``segment.segmenter: hf`` loads)."""
    from vln3d.models.seg_training import export_pretrained
    from vln3d.pipeline.read import stage_records
    from vln3d.store.codecs import load_artifact

    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise Vln3dError(f"--out {out}: exists and is not an empty folder; give a new folder for the model")
    if "train_segmenter" not in engine.pipeline.by_name:
        flags = f" --pipeline vln3d.stages:segmenter_pipeline{flags}"
    records, which = stage_records(engine, "train_segmenter", flags)
    (rec,) = records.values()
    config = load_artifact(engine.objects, rec["outputs"]["config"])
    with publishing_dir(out) as tmp:  # lands whole over the empty --out (checked above), or not at all
        export_pretrained(config, Path(load_artifact(engine.objects, rec["outputs"]["weights"])), tmp)
    miou = load_artifact(engine.objects, rec["outputs"]["metrics"])["final"]["val"]["miou"]
    print(f"wrote the segmenter (held-out mIoU {miou}) to {out} from {which}, key {rec['key'][:19]}...; use it: "
          f"--set segment.segmenter=hf --set segment.model_dir={shlex.quote(str(out))}")
    return 0


def _export_backbone(engine: Engine, args: argparse.Namespace, flags: str) -> int:
    """train_backbone's ResNet as a safetensors file (what ``rgb_extract.weights`` loads)."""
    from vln3d.pipeline.read import stage_records
    from vln3d.store.codecs import load_artifact

    if "train_backbone" not in engine.pipeline.by_name:
        flags = f" --pipeline vln3d.stages:segmenter_pipeline{flags}"
    records, which = stage_records(engine, "train_backbone", flags)
    (rec,) = records.values()
    params = rec.get("params", {})
    write_bytes(Path(args.out), Path(load_artifact(engine.objects, rec["outputs"]["weights"])).read_bytes())
    m = load_artifact(engine.objects, rec["outputs"]["metrics"])
    name = params.get("backbone", "resnet18")
    print(f"wrote the {name} backbone (held-out mAP {m['final']['val']['map']}, class prior "
          f"{m['class_prior']['map']}) to {args.out} from {which}, key {rec['key'][:19]}...; use it: "
          f"--set rgb_extract.backbone={name} --set rgb_extract.weights={shlex.quote(str(args.out))} "
          f"--set rgb_extract.input_size={m['input_size']}")
    return 0


def export_rgb_tsv(store: FeatureStore, out: Path) -> int:
    """The ``rgb_features`` store as an R2R feature TSV (sorted by scan, then viewpoint); returns the count."""
    import numpy as np

    from vln3d.data.rgb_tsv import Row, write_tsv

    def rows() -> Iterator[Row]:
        for scan in store.scans:
            idx = store.index(scan)
            for vp in sorted(idx["viewpoints"]):
                yield Row(scan, vp, int(idx["image_w"]), int(idx["image_h"]), int(idx["vfov"]),
                          np.asarray(store.get(scan, vp)))

    return write_tsv(rows(), Path(out))


# What a reader of an exported HDF5 file needs to know, written on the file (HAMT's precompute
# script writes scanId / viewpointId / image_w / image_h / vfov; DUET's reader takes rows as views).
LAYOUTS = {
    "encode": {"rows": "tokens", "tokens": 16, "channels": 2048, "dtype": "float16",
               "token_layout": "row i is cell (i // 4, i % 4) of F_sem's 4 x 4 grid over the viewpoint's "
                               "voxel grid (x, then y; world-aligned, centred on the viewpoint)",
               "not_views": "rows are 16 world-fixed cells of ONE viewpoint, not the 36 views a VLN-DUET / "
                            "VLN-HAMT reader indexes: such a reader needs a token type and a cell position "
                            "instead of the view angle, and must read all 2048 channels"},
    "encode:views": {"rows": "views", "tokens": 36, "channels": 2048, "dtype": "float16",
                     "token_layout": "row ix is the view at heading (ix % 12) * 30 deg (clockwise from world +y), "
                                     "elevation (ix // 12 - 1) * 30 deg (the simulator's order): the mean of F_sem's "
                                     "cells whose centre lies in the view's 75.2 deg horizontal field of view; the "
                                     "three elevations of a heading are equal (F_sem has no elevation axis)"},
    "encode:pooled": {"rows": "pooled", "tokens": 1, "channels": 2048, "dtype": "float16",
                      "token_layout": "row 0 is the mean of F_sem's 16 cells"},
    "rgb_features": {"rows": "views", "tokens": 36, "dtype": "float32",
                     "token_layout": "row ix is the view at heading (ix % 12) * 30 deg, elevation "
                                     "(ix // 12 - 1) * 30 deg (the simulator's order)"},
}


FEATURE_ROWS = {
    "tokens": "(16, 2048) float16, 16 world-fixed cells of F_sem (not 36 views: see the file's attributes)",
    "views": "(36, 2048) float16, the 36 views in the simulator's order, each the mean of the F_sem cells in its "
             "horizontal field of view (a DUET / HAMT image-feature reader takes it unchanged)",
    "pooled": "(1, 2048) float16, the mean of F_sem's 16 cells (one 3D token per viewpoint)",
}


def export_hdf5(store: FeatureStore, out: Path, stage: str = "encode",
                records: Mapping[str, Mapping[str, Any]] | None = None, rows: str = "tokens",
                extent_m: float = 8.0) -> int:
    """One dataset per "<scan>_<viewpoint>" (the keys VLN-HAMT / VLN-DUET read), with attributes
    saying what the rows are (:data:`LAYOUTS`) and which run made them; returns the count. F_sem
    (``stage`` encode) is written as its ``rows``: ``tokens`` (16 cells), ``views`` (36, in the
    simulator's order: :mod:`vln3d.data.token_views`) or ``pooled`` (1)."""
    import h5py
    import numpy as np

    import vln3d
    from vln3d.data.token_views import IMAGE_H, IMAGE_W, VFOV_DEG, as_views, pooled

    shape = {"tokens": lambda a: a, "views": lambda a: as_views(a, extent_m), "pooled": pooled}[rows]
    n = 0
    with replacing(Path(out)) as tmp, h5py.File(tmp, "w") as f:
        layout = LAYOUTS.get(f"{stage}:{rows}" if stage == "encode" and rows != "tokens" else stage, {})
        f.attrs.update({"producer": f"vln3d {vln3d.__version__}", "stage": stage, **layout})
        view = {}
        for scan, vp in store.viewpoints():
            data = np.asarray(store.get(scan, vp))
            d = f.create_dataset(f"{scan}_{vp}", data=shape(data) if stage == "encode" else data)
            if stage != "encode" or rows == "views":  # HAMT's per-view attributes, as its own script writes
                if scan not in view:
                    index = store.index(scan) if stage != "encode" else {}
                    view[scan] = {k: index.get(k, default) for k, default in
                                  (("image_w", IMAGE_W), ("image_h", IMAGE_H), ("vfov", VFOV_DEG))}
                d.attrs.update(view[scan])
            d.attrs.update({"scanId": scan, "viewpointId": vp})
            if records is not None:
                d.attrs.update({"unit_key": records[scan]["key"], "stage_version": records[scan]["version"]})
            n += 1
    return n


def cmd_export(args: argparse.Namespace) -> int:
    """`pipeline export`."""
    return export(args, engine_of(args, read_only=True))


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This module's commands, each with its handler."""
    e = command(sub, "export", "write artifacts in formats other codebases read", cmd_export)
    common(e, partitions=False)
    e.add_argument("what", choices=["features", "trajectories", "navigator", "rgb", "segmenter", "backbone"],
                   help="features: F_sem of every encoded viewpoint (HDF5); trajectories: the trained "
                        "navigator's greedy trajectories of one split (leaderboard JSON); navigator: its "
                        "weights (safetensors, for train_navigator.init_weights); rgb: the rgb_features "
                        "(36 views per viewpoint) as an R2R feature TSV or HDF5; segmenter: train_segmenter's "
                        "model as a transformers folder (for segment.model_dir); backbone: train_backbone's ResNet "
                        "(safetensors, for rgb_extract.weights)")
    e.add_argument("--format", choices=["hdf5", "json", "tsv", "safetensors", "transformers"],
                   help="features: hdf5; rgb: tsv (default) or hdf5; trajectories: json; navigator: safetensors")
    e.add_argument("--split", help="trajectories only: the evaluation split (e.g. val_unseen)")
    e.add_argument("--layout", choices=["tokens", "views", "pooled"], help="features only: F_sem's 16 cells "
                   "(default), 36 views in the simulator's order (a DUET / HAMT reader takes it), or 1 pooled row")
    e.add_argument("--out", required=True, type=Path, help="the file to write (replaced atomically)")
    e.add_argument("--draw", metavar="INSTR_ID", help="trajectories only: then score them and draw this one (best, "
                   "worst or an instr_id) on its floor plan, as `pipeline evaluate --draw` does (with --png)")
    e.add_argument("--png", type=Path, metavar="FILE", help="--draw: the picture to write")
