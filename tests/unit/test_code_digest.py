"""Code digests move with code only: comments, docstrings and blank lines leave them; helpers are
found through imports; records made with the old digest stay current (migration)."""

from __future__ import annotations

from vln3d.pipeline.code import code_modules, legacy_code_digest, stripped
from vln3d.stages import default_pipeline

SRC = '''"""Module doc."""
import numpy as np


def f(x):
    """Square it."""
    # why: the kernel wants floats
    return np.asarray(x, float) ** 2  # trailing note
'''


def test_comments_docstrings_and_blank_lines_do_not_count() -> None:
    same = [
        SRC.replace("# why: the kernel wants floats", "# reworded entirely"),
        SRC.replace('"""Square it."""', '"""Square the input, elementwise."""'),
        SRC.replace('    """Square it."""\n', ""),  # docstring removed
        SRC.replace("\n\n\ndef", "\n\n\n\n\ndef"),
        SRC.replace('"""Module doc."""\n', '"""A longer\nmodule doc."""\n'),
    ]
    for text in same:
        assert stripped(text) == stripped(SRC), text
    for text in (SRC.replace("** 2", "** 3"), SRC.replace("float", "int"), SRC + "\nX = 'a string'\n"):
        assert stripped(text) != stripped(SRC), text


def test_helpers_are_found_through_imports() -> None:
    stages = {s.name: s for s in default_pipeline().stages}
    vox = stages["voxelize"]
    assert "vln3d.models.kernels" in code_modules(vox.fn, (), vox.code_roots)  # even with nothing declared
    assert code_modules(vox.fn, ()) == ["vln3d.stages.voxelize"]  # no roots: its own module only
    nav = code_modules(stages["train_navigator"].fn, (), stages["train_navigator"].code_roots)
    assert {"vln3d.nav.rollout", "vln3d.nav.model", "vln3d.nav.metrics"} <= set(nav)
    assert not [m for m in nav if m.startswith(("vln3d.pipeline", "vln3d.store", "vln3d.viz"))]


def test_records_with_the_old_digest_stay_current() -> None:
    for stage in default_pipeline().stages:
        old = legacy_code_digest(stage.fn, stage.code)
        assert stage.code_is_current(old) and stage.code_is_current(stage.code_digest)
        assert not stage.code_is_current("sha256:" + "0" * 64)
