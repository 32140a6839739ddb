import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from vln3d.pipeline.keys import UnhashableError, cache_key, canonical_bytes, keyed_params, params_digest, tree_digest
from vln3d.pipeline.stage import Partition


@dataclass(frozen=True)
class P:
    a: int = 1
    b: float = 0.5
    names: tuple[str, ...] = ("x",)
    model_dir: str = field(default="/abs/path", metadata={"key": False})


def test_canonical_is_sorted_and_compact():
    assert canonical_bytes({"b": 1, "a": [1, 2.5, None, True]}) == b'{"a":[1,2.5,null,true],"b":1}'


@pytest.mark.parametrize("bad", [math.nan, math.inf, np.float32(1.0), Path("x"), object(), {1: 2}])
def test_unhashable_values_are_errors(bad):
    with pytest.raises(UnhashableError):
        canonical_bytes({"v": bad}, "params")


def test_key_false_fields_are_recorded_not_keyed():
    assert "model_dir" not in keyed_params(P(), "p")
    assert params_digest(P(model_dir="/a"), "p") == params_digest(P(model_dir="/b"), "p")
    assert params_digest(P(a=2), "p") != params_digest(P(), "p")


@dataclass(frozen=True)
class Inner:
    n: int = 1


@dataclass(frozen=True)
class P2:  # P plus two fields added later
    a: int = 1
    b: float = 0.5
    names: tuple[str, ...] = ("x",)
    model_dir: str = field(default="/abs/path", metadata={"key": False})
    workers: int = field(default=1, metadata={"key": "non_default"})
    inner: Inner = field(default_factory=Inner, metadata={"key": "non_default"})


def test_non_default_fields_are_keyed_only_when_set():
    assert params_digest(P2(), "p") == params_digest(P(), "p")  # adding them kept the old keys
    assert params_digest(P2(workers=2), "p") != params_digest(P2(), "p")
    assert params_digest(P2(inner=Inner(2)), "p") != params_digest(P2(), "p")
    assert keyed_params(P2(workers=2), "p")["workers"] == 2


def test_cache_key_depends_on_each_part():
    base = dict(stage="s", version="1", partition="a/b", params_dig="sha256:" + "0" * 64,
                inputs={"x": "sha256:" + "1" * 64}, sources={})
    k = cache_key(**base)
    assert k.startswith("sha256:") and len(k) == 71
    for change in [{"stage": "t"}, {"version": "2"}, {"partition": "a/c"},
                   {"params_dig": "sha256:" + "2" * 64}, {"inputs": {"x": "sha256:" + "3" * 64}},
                   {"sources": {"f": "sha256:" + "4" * 64}}]:
        assert cache_key(**{**base, **change}) != k, change
    assert cache_key(**base) == k


def test_tree_digest_ignores_insertion_order():
    assert tree_digest({"a": "1", "b": "2"}) == tree_digest({"b": "2", "a": "1"})
    assert tree_digest({"a": "1", "b": "2"}) != tree_digest({"a": "2", "b": "1"})


def test_partition_seed_is_stable_and_distinct():
    a, b = Partition("s", "v1"), Partition("s", "v2")
    assert a.seed(0) == Partition("s", "v1").seed(0)
    assert len({a.seed(0), b.seed(0), a.seed(1)}) == 3
    assert a.id == "s/v1" and Partition("s").id == "s" and Partition().id == "*"


def test_non_default_without_a_default_is_an_error_naming_the_field():
    @dataclass(frozen=True)
    class NoDefault:
        workers: int = field(metadata={"key": "non_default"})

    with pytest.raises(UnhashableError, match=r"p\.workers: key='non_default' needs a default"):
        keyed_params(NoDefault(workers=2), "p")


@dataclass(frozen=True)
class _Schedule:
    lr: float = 1e-4
    norm: str = field(default="decision", metadata={"key": "non_default"})
    path: str = field(default="", metadata={"key": False})


@dataclass(frozen=True)
class _Outer:
    seed: int = 0
    schedule: _Schedule = field(default_factory=_Schedule)


def test_key_metadata_holds_in_nested_params():
    """A new nested option at its default leaves the key as it was before the option existed."""

    @dataclass(frozen=True)
    class _Before:
        lr: float = 1e-4

    @dataclass(frozen=True)
    class _OuterBefore:
        seed: int = 0
        schedule: _Before = field(default_factory=_Before)

    assert keyed_params(_Outer(), "p") == keyed_params(_OuterBefore(), "p") == {"seed": 0, "schedule": {"lr": 1e-4}}
    assert params_digest(_Outer(schedule=_Schedule(path="/a")), "p") == params_digest(_OuterBefore(), "p")
    assert keyed_params(_Outer(schedule=_Schedule(norm="episode")), "p")["schedule"] == {"lr": 1e-4, "norm": "episode"}


def test_a_field_that_used_to_follow_another_is_keyed_where_it_no_longer_does():
    """``("unless_equal", "positions")``: before ``view_angles`` existed the views' angles followed
    ``positions``; configs where they still agree keep their keys, the others get new ones."""

    @dataclass(frozen=True)
    class Before:
        positions: bool = True

    @dataclass(frozen=True)
    class After:
        positions: bool = True
        view_angles: bool = field(default=True, metadata={"key": ("unless_equal", "positions")})

    for pos in (True, False):
        assert keyed_params(After(positions=pos, view_angles=pos), "p") == keyed_params(Before(pos), "p")
    assert keyed_params(After(positions=False), "p") == {"positions": False, "view_angles": True}
    assert keyed_params(After(view_angles=False), "p") == {"positions": True, "view_angles": False}

    @dataclass(frozen=True)
    class Wrong:
        x: bool = field(default=True, metadata={"key": ("unless_equal", "nothing")})

    with pytest.raises(UnhashableError, match=r"p\.x: key=.*a sibling field"):
        keyed_params(Wrong(), "p")


def test_the_navigators_new_options_leave_every_earlier_key_alone():
    """view_angles, critic_hidden (NavigatorConfig); device, precision, tf32, teacher_weights
    (train_navigator): at their defaults the keyed params are the earlier ones."""
    from vln3d.nav.configs import NavigatorConfig
    from vln3d.stages.train_navigator import Params

    keyed = keyed_params(Params(), "train_navigator")
    assert not {"device", "precision", "tf32", "teacher_weights"} & set(keyed)
    assert not {"view_angles", "critic_hidden"} & set(keyed["model"])
    assert keyed_params(Params(model=NavigatorConfig(positions=False)), "t")["model"]["view_angles"] is True
    assert keyed_params(Params(precision="bf16"), "t")["precision"] == "bf16"
