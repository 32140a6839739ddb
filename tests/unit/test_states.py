"""The engine's states and result statuses are enums (vln3d.pipeline.states, vln3d.progress.Tick):
no string literal of theirs is compared anywhere else in vln3d's source, and what the CLI prints
and its JSON holds is the same strings as before the enums."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import orjson
import pytest

from vln3d.pipeline.states import Direction, State, Status
from vln3d.progress import Progress, Tick

SRC = Path(__file__).resolve().parents[2] / "src" / "vln3d"
OWNERS = {SRC / "pipeline" / "states.py", SRC / "progress.py"}
WORDS = {m.value for e in (State, Status, Direction, Tick) for m in e}


def _literals(node: ast.AST) -> list[str]:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.Tuple | ast.List | ast.Set):
        return [v for elt in node.elts for v in _literals(elt)]
    return []


def compared_words(root: Path = SRC) -> list[str]:
    """file:line of each comparison with a state / status word as a string literal under ``root``."""
    found = []
    for path in sorted(root.rglob("*.py")):
        if path in OWNERS:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Compare):
                words = [w for side in (node.left, *node.comparators) for w in _literals(side) if w in WORDS]
                if words:
                    found.append(f"{path.relative_to(root)}:{node.lineno} compares {words}")
    return found


def test_no_state_or_status_word_is_compared_as_a_string_outside_its_enum() -> None:
    assert compared_words() == []


def test_the_check_finds_a_comparison_with_a_literal(tmp_path: Path) -> None:
    (tmp_path / "x.py").write_text('def f(u):\n    return u.state == "FRESH" or u.status in ("ok", "cached")\n')
    assert compared_words(tmp_path) == ["x.py:2 compares ['FRESH']", "x.py:2 compares ['ok', 'cached']"]


def test_the_enums_print_and_serialise_as_the_strings_they_replaced() -> None:
    assert [str(s) for s in State] == ["FRESH", "STALE", "MISSING", "BLOCKED", "ERROR"]
    assert [str(s) for s in Status] == ["ok", "cached", "failed", "skipped"]
    assert orjson.dumps({"state": State.STALE, "status": Status.OK}) == b'{"state":"STALE","status":"ok"}'
    assert json.dumps([Direction.PUSH]) == '["push"]' and f"{State.FRESH:<8}|" == "FRESH   |"
    assert State.FRESH == "FRESH" and Status("cached") is Status.CACHED


def test_a_result_status_is_counted_as_its_tick_and_an_unknown_word_is_an_error() -> None:
    assert [s.tick for s in Status] == [Tick.DONE, Tick.CACHED, Tick.FAILED, Tick.FAILED]
    assert [s.done for s in Status] == [True, True, False, False]
    bar = Progress("x", 4, enabled=False)
    for s in Status:
        bar.update(s.tick)
    assert (bar.done, bar.cached, bar.failed) == (1, 1, 2)
    bar.update("ok")  # the floors below the engine (training loops) still name ticks by their strings
    assert bar.done == 2
    with pytest.raises(ValueError, match="'skiped' is not a valid Tick"):
        bar.update("skiped")  # was counted as failed, silently


def test_a_progress_line_fits_the_terminal_and_leaves_out_zero_counts(monkeypatch) -> None:
    import io

    from vln3d.progress import Progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setenv("COLUMNS", "60")
    monkeypatch.delenv("VLN3D_QUIET", raising=False)
    out = Tty()
    bar = Progress("navigator iters with a long label", 100, out)
    bar.update("ok", 3)
    bar.close()
    assert "cached" not in bar.line() and "failed" not in bar.line() and "3/100" in bar.line()
    bar.update("cached", 2)  # two kinds: each is named
    assert "done 3, cached 2" in bar.line() and "5/100" in bar.line()
    drawn = [line.split("\r")[-1].replace("\x1b[K", "") for line in out.getvalue().splitlines() if line]
    assert drawn and all(len(line) <= 60 for line in drawn)


def test_a_training_bar_shows_the_loss_and_the_last_evaluation(monkeypatch) -> None:
    """What the training loops hand the bar (their curve points): losses, SR, balanced accuracy;
    an evaluation's values stay on the bar until the next one."""
    import io

    from vln3d.progress import Progress

    monkeypatch.delenv("VLN3D_QUIET", raising=False)
    out = io.StringIO()
    nav = Progress("navigator iters", 60, out, interval=0.0)
    nav.track({"iteration": 1, "il": 1.23456, "rl": -0.5, "sampled_sr": 0.25, "val_seen_sr": 0.3125,
               "val_seen_spl": 0.2})
    nav.update("ok")
    nav.track({"iteration": 2, "il": 1.1, "rl": -0.4, "sampled_sr": 0.5})
    nav.update("ok")
    line = nav.line()
    assert "il 1.1, rl -0.4, sampled SR 0.5, val_seen SR 0.312" in line and "spl" not in line
    assert "il 1.23" in out.getvalue()  # drawn as it went (not a tty: a line per update here)
    pre = Progress("pretrain steps", 100, io.StringIO())
    pre.track({"step": 50, "loss": 0.6931, "val_paper": {"acc": 0.6, "bacc": 0.6123}, "lr": 0.001})
    assert "loss 0.693, val_paper bacc 0.612" in pre.line() and "lr" not in pre.line()
    seg = Progress("segmenter", 10, io.StringIO())
    seg.track({"step": 5, "loss": 1.5, "val_miou": 0.4321, "train_pixel_acc": 0.9})
    assert "loss 1.5, val mIoU 0.432" in seg.line() and "pixel" not in seg.line()
    rgb = Progress("backbone", 10, io.StringIO())
    rgb.track({"step": 5, "loss": 0.03, "val_map": 0.6543, "val_f1": 0.5})
    assert "loss 0.03, val mAP 0.654" in rgb.line() and "f1" not in rgb.line()
