"""Text for people: one unit's detail and metrics tables (``--json`` prints the data instead)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from vln3d import digests

# Display names and units of the metrics the stages write (R2R navigation, region queries).
COLUMNS = {"episodes": "episodes", "ne": "NE (m)", "sr": "SR", "osr": "OSR", "spl": "SPL", "tl": "TL (m)",
           "ndtw": "nDTW", "sdtw": "SDTW", "steps": "steps", "n": "queries", "acc": "acc", "bacc": "bacc"}


def metrics_table(final: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Rows = splits, columns = metrics (known ones in the usual order, then the rest)."""
    keys: list[str] = []
    for row in final.values():
        keys += [k for k in row if k not in keys and isinstance(row[k], int | float)]
    keys = [k for k in COLUMNS if k in keys] + [k for k in keys if k not in COLUMNS]
    width = max([len("split"), *(len(s) for s in final)])
    heads = [COLUMNS.get(k, k) for k in keys]
    lines = [f"{'split':<{width}}  " + "  ".join(f"{h:>8}" for h in heads)]
    for split, row in final.items():
        cells = []
        for k in keys:
            v = row.get(k)
            if v is None:
                cells.append(f"{'-':>8}")
            elif k in ("episodes", "n"):
                cells.append(f"{int(v):>8d}")
            else:
                cells.append(f"{v:>8.3f}")
        lines.append(f"{split:<{width}}  " + "  ".join(cells))
    return lines


def _metrics(name: str, content: Mapping[str, Any]) -> list[str]:
    out = [f"  {name}:"]
    final = content.get("final")
    if isinstance(final, Mapping) and final and all(isinstance(v, Mapping) for v in final.values()):
        out += ["    " + line for line in metrics_table(final)]
    if content.get("empty_splits"):
        out.append(f"    not evaluated (no episodes): {', '.join(content['empty_splits'])}")
    curve = content.get("curve")
    if isinstance(curve, list) and curve:
        last = {k: v for k, v in curve[-1].items() if isinstance(v, int | float)}
        out.append(f"    curve: {len(curve)} points; last: " + ", ".join(f"{k} {v:g}" for k, v in last.items()))
    rest = [k for k in content if k not in ("final", "empty_splits", "curve")]
    for k in rest:
        v = content[k]
        text = ", ".join(map(str, v)) if isinstance(v, list) else str(v)
        out.append(f"    {k}: {text[:100]}")
    return out


def _short(digest: str) -> str:
    return digests.short(digest)


def unit_text(detail: Mapping[str, Any]) -> str:
    """``pipeline inspect stage@partition`` for people: provenance, outputs, metrics as tables."""
    lines = [f"{detail['unit']}  v{detail['version']}  key {_short(detail['key'])}"
             + ("" if detail["code_current"] else "  (code changed since this ran)")]
    params = ", ".join(f"{k}={v}" for k, v in detail["params"].items())
    lines.append(f"  params: {params[:300]}{'...' if len(params) > 300 else ''}")
    if detail["inputs"]:
        lines.append("  inputs: " + ", ".join(f"{k} {_short(v)}" for k, v in detail["inputs"].items()))
    if detail["sources"]:
        lines.append("  sources: " + ", ".join(f"{k} {_short(v)}" for k, v in detail["sources"].items()))
    env, timing = detail["env"], detail["timing"]
    versions = ", ".join(f"{k} {env[k]}" for k in ("python", "numpy", "torch") if k in env)
    lines.append(f"  ran: {timing.get('started')} for {timing.get('seconds', 0):.1f} s on {env.get('host')} "
                 f"({versions})")
    lines.append("  outputs:")
    tables = []
    for name, o in detail["outputs"].items():
        text = f"    {name:<14} {o['kind']:<10} {o['bytes'] / 1e6:9.3f} MB  {_short(o['digest'])}"
        if "shape" in o:
            text += f"  {o['dtype']} {tuple(o['shape'])}"
            if "min" in o:
                text += f"  min {o['min']:.4g} max {o['max']:.4g} mean {o['mean']:.4g} nonzero {o['nonzero']}"
        elif "rows" in o:
            text += f"  {o['rows']} rows"
        elif o["kind"] == "json":
            c = o.get("content")
            text += f"  {type(c).__name__} of {len(c)}" if isinstance(c, list | dict) else f"  {c!r}"[:80]
            if name == "metrics" and isinstance(c, Mapping):
                tables += _metrics(name, c)
        if o.get("stored") is False:
            text += "  (transient: not stored, recomputed to show; --keep stores it)"
        lines.append(text)
    lines += tables
    lines.append("  (everything, a JSON output's whole content included: --json)")
    return "\n".join(lines)


def units_text(units: list[dict[str, str]]) -> str:
    """The units of a stage (or of one scan), a line each."""
    width = max([len(u["unit"]) for u in units] or [4])
    lines = [f"{u['unit']:<{width}}  {u['state']:<8} {u['cause']}".rstrip() for u in units]
    counts: dict[str, int] = {}
    for u in units:
        counts[u["state"]] = counts.get(u["state"], 0) + 1
    lines.append(f"{len(units)} units: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    return "\n".join(lines)
