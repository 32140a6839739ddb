"""`pipeline evaluate`: score a submission file on an R2R split."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from vln3d.cli.args import command
from vln3d.errors import Vln3dError

R2R_ENV, CONNECTIVITY_ENV = "VLN3D_R2R_DIR", "VLN3D_CONNECTIVITY_DIR"
# The same means under the names Matterport3DSimulator's tasks/R2R/eval.py reports (fractions, metres).
EVAL_PY = {"tl": "length", "ne": "nav_error", "osr": "oracle success_rate", "sr": "success_rate", "spl": "spl"}
# ... and under VLN-DUET's names (its eval reports these too)
DUET = {"ne": "nav_error", "oracle_error": "oracle_error", "sr": "sr", "osr": "oracle_sr", "spl": "spl",
        "ndtw": "nDTW", "sdtw": "SDTW", "cls": "CLS", "tl": "lengths", "steps": "steps"}


def add_parsers(sub: argparse._SubParsersAction) -> None:
    e = command(sub, "evaluate", "score trajectories (R2R submission format) on a split", cmd_evaluate)
    e.add_argument("--split", required=True, help="train | val_seen | val_unseen | any R2R_<split>.json")
    e.add_argument("--trajectories", required=True, type=Path, help="submission JSON")
    e.add_argument("--r2r-dir", type=Path, help=f"folder with R2R_<split>.json (default: ${R2R_ENV})")
    e.add_argument("--connectivity-dir", type=Path, help=f"graphs (default: ${CONNECTIVITY_ENV})")
    e.add_argument("--allow-missing", action="store_true", help="score a subset of the split's instructions "
                   "(default: every instruction of the split needs a trajectory)")
    e.add_argument("--per-instruction", type=Path, metavar="FILE", help="also write each instruction's scores "
                   "(JSON lines: instr_id, ne, sr, osr, spl, tl, ndtw, sdtw, cls, oracle_error, steps)")
    e.add_argument("--json", action="store_true", help="print the metrics as JSON (vln3d's and eval.py's names)")
    e.add_argument("--draw", metavar="INSTR_ID", help="draw this instruction's episode from above (with --png; best "
                   "or worst: the scored one with the highest SR, then lowest NE, or the reverse): the reference "
                   "path, the predicted path and the graph, on the floor plan with --data-root")
    e.add_argument("--png", type=Path, metavar="FILE", help="--draw: the picture to write")
    e.add_argument("--data-root", type=Path, default=argparse.SUPPRESS,
                   help="--draw: a dataset root (Matterport3D layout) whose house mesh gives the floor plan")
    a = command(sub, "ablate", "the paper's Table 2: train and evaluate its six rows (3D, RGB, RGB*, "
                               "3D + RGB, 3D + RGB*, 3D + RGB* with 30 actions) and write the table", cmd_ablate)
    a.add_argument("--config", default=argparse.SUPPRESS,
                   help="an RGB-pipeline config with an ablate section (before or after the command)")
    a.add_argument("--store", default=argparse.SUPPRESS, help="artifact store (default: $VLN3D_STORE, else ./store)")
    a.add_argument("--data-root", default=argparse.SUPPRESS, help="dataset root (Matterport3D layout)")
    a.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value, e.g. ablate.settings=[3D,RGB] (repeatable)")
    a.add_argument("--quiet", action="store_true", help="no progress lines")


def data_dir(given: Path | None, env: str, flag: str) -> Path:
    """A data folder from its flag, else its environment variable; an error names both."""
    if given is not None:
        return given
    if os.environ.get(env):
        return Path(os.environ[env])
    raise Vln3dError(f"give {flag} or set ${env}")


def cmd_evaluate(args: argparse.Namespace) -> int:
    from vln3d.data.r2r import load_split, split_path
    from vln3d.nav.metrics import GraphCache, evaluate, load_submission

    r2r = data_dir(args.r2r_dir, R2R_ENV, "--r2r-dir")
    conn = data_dir(args.connectivity_dir, CONNECTIVITY_ENV, "--connectivity-dir")
    if (args.draw is None) != (args.png is None):
        raise Vln3dError("--draw INSTR_ID and --png FILE go together: the instruction to draw and where")
    if not split_path(r2r, args.split).is_file():
        there = sorted(p.name[4:-5] for p in Path(r2r).glob("R2R_*.json"))
        raise Vln3dError(f"--split {args.split!r}: {r2r} has no R2R_{args.split}.json (splits there: "
                         f"{', '.join(there) or 'none'})")
    episodes = load_split(r2r, args.split)
    sub = load_submission(args.trajectories)
    graphs = GraphCache(conn)
    means, per = evaluate(sub, episodes, graphs, allow_missing=args.allow_missing)
    if not means.get("episodes"):
        raise Vln3dError(f"{args.trajectories}: no trajectory of split {args.split} to score "
                         f"({len(sub)} given): nothing to report")
    extra = _field_scores(sub, episodes, graphs)
    for name in ("cls", "oracle_error"):
        means[name] = sum(e[name] for e in extra.values()) / len(extra)
    if args.per_instruction is not None:
        _write_lines(args.per_instruction, per, extra)
    if args.json:
        import orjson

        doc = {"split": args.split, **means, "episodes": int(means["episodes"]),
               **{name: means[k] for k, name in EVAL_PY.items()}, "duet": {name: means[k] for k, name in DUET.items()}}
        sys.stdout.write(orjson.dumps(doc, option=orjson.OPT_INDENT_2).decode() + "\n")
    else:
        print(format_metrics(args.split, means))
    if args.draw is not None:
        iid = _chosen(args.draw, per)
        _draw(args, iid, episodes, sub, graphs, {**vars(per[iid]), **extra[iid]} if iid in per else {})
    return 0


def _chosen(draw: str, per: dict) -> str:
    """``--draw``'s instr_id: as given, or ``best`` / ``worst`` (by success, then navigation error;
    ties to the first instr_id)."""
    if draw not in ("best", "worst"):
        return draw
    sign = 1 if draw == "best" else -1
    return min(per, key=lambda iid: (-sign * per[iid].sr, sign * per[iid].ne, iid))


def _draw(args: argparse.Namespace, iid: str, episodes: list, sub: dict, graphs: object, scores: dict) -> None:
    """`--draw`: the episode of one scored instruction, as a picture (vln3d.viz.episode)."""
    from vln3d.data.layout import ScanLayout
    from vln3d.data.ply import read_ply
    from vln3d.viz.episode import episode_png

    if iid not in sub or not scores:
        some = ", ".join(sorted(sub)[:3])
        raise Vln3dError(f"--draw {iid!r}: {args.trajectories} has no scored trajectory of that instr_id "
                         f"on split {args.split} (e.g. {some}; or best, worst)")
    ep = next(e for e in episodes if iid in e.instr_ids())
    graph = graphs(ep.scan)  # type: ignore[operator]
    xyz = faces = None
    root = getattr(args, "data_root", None)
    if root is not None:
        mesh_path = ScanLayout(Path(root), ep.scan).mesh_path
        if not mesh_path.is_file():
            raise Vln3dError(f"--data-root {root}: no house mesh {mesh_path} for the floor plan of scan {ep.scan}")
        mesh = read_ply(mesh_path)
        xyz, faces = mesh.xyz, mesh.faces
    from vln3d.nav.path_scores import without_repeats

    text = ep.instructions[ep.instr_ids().index(iid)]
    episode_png(graph, ep.path, without_repeats(list(sub[iid])), scores, iid, text, args.png, xyz, faces)
    print(f"wrote {args.png}: {iid} (scan {ep.scan}) from above"
          f"{', on the floor plan of ' + str(mesh_path) if root is not None else ''}",
          file=sys.stderr if args.json else sys.stdout)  # --json: stdout holds the JSON alone


def _field_scores(sub: dict, episodes: list, graphs: object) -> dict[str, dict[str, float]]:
    """instr_id -> CLS and oracle error (vln3d.nav.path_scores) of each scored trajectory."""
    from vln3d.nav.path_scores import cls, oracle_error, without_repeats

    by_id = {iid: ep for ep in episodes for iid in ep.instr_ids()}
    out = {}
    for iid, path in sub.items():
        ep, graph = by_id[iid], graphs(by_id[iid].scan)  # type: ignore[operator]
        visited = without_repeats(list(path))
        out[iid] = {"cls": cls(graph, visited, ep.path), "oracle_error": oracle_error(graph, visited, ep.path[-1])}
    return out


def _write_lines(path: Path, per: dict, extra: dict[str, dict[str, float]]) -> None:
    """One JSON object per instruction, in instr_id order, written atomically."""
    import dataclasses

    import orjson

    from vln3d.atomic import write_bytes

    lines = [orjson.dumps({"instr_id": iid, **dataclasses.asdict(per[iid]), **extra[iid]}) for iid in sorted(per)]
    write_bytes(Path(path), b"\n".join(lines) + b"\n", durable=False)


def cmd_ablate(args: argparse.Namespace) -> int:
    from vln3d.config import apply_overrides, load_config
    from vln3d.experiments.ablate import ablate, markdown
    from vln3d.pipeline import Engine

    if not getattr(args, "config", None):
        raise Vln3dError("pipeline ablate needs --config: an RGB-pipeline config with an ablate section "
                         "(configs/ablation.yaml)")
    config = apply_overrides(load_config(args.config), args.set)
    table = ablate(config, lambda c: Engine.from_config(c, store=getattr(args, "store", None),
                                                   data_root=getattr(args, "data_root", None)),
                   progress=not args.quiet)
    out = Path(table["out"])
    print(markdown(table))
    print(f"\nwrote {out / 'ablation.md'}, {out / 'ablation.json'} and the plot {out / 'ablation.png'}")
    return 0


def format_metrics(split: str, m: dict[str, float]) -> str:
    line = (f"{split}: {int(m['episodes'])} instructions  NE {m['ne']:.2f} m  SR {m['sr']:.3f}  OSR {m['osr']:.3f}  "
            f"SPL {m['spl']:.3f}  TL {m['tl']:.2f} m  nDTW {m['ndtw']:.3f}  SDTW {m['sdtw']:.3f}")
    if "cls" in m:
        line += f"  CLS {m['cls']:.3f}  OE {m['oracle_error']:.2f} m"
    return line

