"""`pipeline status`, `dag` and `inspect`: what the store holds, for people or as JSON."""

from __future__ import annotations

import argparse
from pathlib import Path

from vln3d.cli.args import command, common, json_flag, remote_flag
from vln3d.cli.common import engine_of, print_json

# Each handler imports the engine parts it uses, so that `pipeline --help` loads none of them.


def cmd_status(args: argparse.Namespace) -> int:
    from vln3d.pipeline.engine import DatasetNotBuilt
    from vln3d.pipeline.states import State
    from vln3d.pipeline.status import status

    engine = engine_of(args, read_only=True)
    try:
        rows = status(engine, stages=args.stage, remote=args.remote is not None)
    except DatasetNotBuilt as e:  # a new store: say so, build nothing
        if args.json:
            print_json({"stages": [], "problems": [], "not_built": str(e)})
        else:
            print(f"{e}; stages: {', '.join(s.name for s in engine.pipeline.order)}")
        return 1 if args.strict else 0
    if args.json:
        print_json({"stages": [r.as_dict(detail=args.detail) for r in rows],
                     "problems": [{"scan": s, "viewpoint": v, "cause": c} for s, v, c in engine.problems]})
    else:
        w = max([18, *(len(r.stage) + 1 for r in rows)])
        rcol = f" {'remote':>7}" if args.remote is not None else ""
        print(f"{'stage':<{w}} {'scan':<16} {'state':<8} {'fresh':>6} {'stale':>6} {'missing':>8}{rcol}  cause")
        for r in rows:
            causes = "; ".join(f"{c} (x{n})" for c, n in r.causes.most_common(3))
            held = f" {r.remote:>7}" if r.remote is not None else ""
            print(f"{r.stage:<{w}} {r.scan:<16} {r.state:<8} {r.fresh:>6} {r.stale:>6} {r.missing:>8}{held}  {causes}")
            if args.detail:
                for u in r.units:
                    if u["state"] != State.FRESH:
                        print(f"    {u['state']:<8} {u['unit']}: {u['cause']}")
        if args.remote is not None and engine.remote is not None:
            n, nbytes, nrec = engine.remote.counts()
            print(f"remote {engine.remote.where}: {n} objects ({nbytes / 1e6:.2f} MB), {nrec} run records; "
                  "'remote': units of the current keys it holds (record and objects)")
    problems = engine.problems
    if problems and not args.json:
        print(f"dataset problems ({len(problems)}):")
        for scan, vp, why in problems[:20]:
            print(f"    dataset@{scan} {vp!r}: {why}")
    fresh = all(r.state is State.FRESH for r in rows) and not problems
    return 1 if args.strict and not fresh else 0


def cmd_dag(args: argparse.Namespace) -> int:
    rows = engine_of(args, read_only=True).pipeline.describe()
    if args.json:
        print_json(rows)
        return 0
    if args.dot or args.mermaid:
        print(dag_dot(rows) if args.dot else dag_mermaid(rows))
        return 0
    for r in rows:
        ins = ", ".join(f"{k}<-{v}" for k, v in r["inputs"].items()) or "(no stage inputs)"
        src = f"  sources: {', '.join(r['sources'])}" if r["sources"] else ""
        print(f"{r['stage']} v{r['version']} [{r['per']}]  {ins}{src}")
        print(f"    -> {', '.join(f'{k}: {v}' for k, v in r['outputs'].items())}")
    return 0


def _edges(rows: list[dict]) -> list[tuple[str, str, str]]:
    """(producer, consumer, "arg <- output") of every input."""
    return [(ref.split(".", 1)[0], r["stage"], f"{arg} <- {ref.split('.', 1)[1]}")
            for r in rows for arg, ref in r["inputs"].items()]


def dag_dot(rows: list[dict]) -> str:
    """The stages as a Graphviz digraph (`pipeline dag --dot | dot -Tpng > dag.png`)."""
    lines = ["digraph vln3d {", "  rankdir=LR;", "  node [shape=box, fontname=Helvetica];"]
    lines += [f'  "{r["stage"]}" [label="{r["stage"]}\\nper {r["per"]}, v{r["version"]}"];' for r in rows]
    lines += [f'  "{a}" -> "{b}" [label="{label}", fontsize=9];' for a, b, label in _edges(rows)]
    return "\n".join([*lines, "}"])


def dag_mermaid(rows: list[dict]) -> str:
    """The stages as a Mermaid flowchart (paste into Markdown on GitHub)."""
    lines = ["flowchart LR"]
    lines += [f'  {r["stage"]}["{r["stage"]} (per {r["per"]})"]' for r in rows]
    lines += [f"  {a} -->|{label.replace('<-', 'from')}| {b}" for a, b, label in _edges(rows)]
    return "\n".join(lines)


def cmd_inspect(args: argparse.Namespace) -> int:
    from vln3d.cli.render import unit_text, units_text
    from vln3d.pipeline import describe as insp

    engine = engine_of(args, read_only=True)
    if not args.target:
        rows = insp.overview(engine)
        if args.json:
            print_json(rows)
            return 0
        for r in rows:
            n = r["partitions"]
            print(f"{r['stage']} v{r['version']} [{r['per']}] {n} partition{'s' if n != 1 else ''}  {r['doc']}")
            for name, o in r["outputs"].items():
                shape = (f"e.g. shape {o['example_shape']}  " if o["example_shape"] is not None else
                         "" if o["artifacts"] else "no units yet  ")
                kept = (f"{o['bytes'] / 1e6:.2f} MB stored" if not o["not_stored"] else
                        f"{o['bytes'] / 1e6:.2f} MB stored, {o['not_stored']} not stored (transient: recomputed "
                        "when read)")
                print(f"    {name:<14} {o['declared']:<32} {shape}{o['artifacts']} artifacts, {kept}")
        return 0
    if args.png or args.ply:
        for kind, path in (("png", args.png), ("ply", args.ply)):
            if path:
                print(f"wrote {path}: {insp.render_view(engine, args.target, kind, path)}")
        return 0
    if args.target.startswith("sha256:"):
        print_json(insp.object_detail(engine, args.target))
        return 0
    units = insp.listing(engine, args.target)
    if units is not None:
        if args.json:
            print_json(units)
        else:
            print(units_text(units))
        return 0
    detail = insp.unit_detail(engine, args.target)
    if args.json:
        print_json(detail)
    else:
        print(unit_text(detail))
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This module's commands, each with its handler."""
    s = command(sub, "status", "FRESH / STALE (with the cause) / MISSING per stage and scan", cmd_status)
    common(s)
    s.add_argument("--stage", action="append", default=[], help="only stage S (repeatable)")
    json_flag(s, "the rows")
    s.add_argument("--strict", action="store_true", help="exit 1 unless everything is FRESH")
    remote_flag(s, "add a column of what it holds (units it could give this store)")
    s.add_argument("--detail", action="store_true", help="one line per unit that is not FRESH")
    d = command(sub, "dag", "the stages, their inputs and outputs, in order", cmd_dag)
    common(d, partitions=False)
    json_flag(d, "the stages")
    d.add_argument("--dot", action="store_true", help="print a Graphviz digraph (pipe to `dot -Tpng`)")
    d.add_argument("--mermaid", action="store_true", help="print a Mermaid flowchart (for Markdown)")
    i = command(sub, "inspect", "what is stored: every stage, one stage's units, or one unit or object in detail",
                    cmd_inspect)
    common(i, partitions=False)
    i.add_argument("target", nargs="?", help="a stage (its units), stage@scan (that scan's units), "
                   "stage@scan/viewpoint or stage@* (one unit), or sha256:... (an object or run record)")
    json_flag(i, "everything (a JSON output's full content included)")
    i.add_argument("--png", type=Path, help="write the unit's picture (e.g. voxelize: bird's-eye + 3D view)")
    i.add_argument("--ply", type=Path, help="export the unit's points (project) or voxel centres (voxelize)")
