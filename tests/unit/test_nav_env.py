"""The graph environment: simulator-style candidate angles, teacher actions, the step limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from realdata import real_data
from vln3d.data.connectivity import NavGraph
from vln3d.data.geometry import angle_feature
from vln3d.data.r2r import Episode, load_split
from vln3d.nav.env import NavEnv, candidates
from vln3d.nav.metrics import GraphCache, evaluate, parse_submission


def star_graph() -> NavGraph:
    """A centre viewpoint with neighbours to the north (+y), east (+x) and up-south-west."""
    pos = np.array([[0, 0, 0], [0, 2, 0], [3, 0, 0], [-1, -1, math.sqrt(2)]], float)
    n = len(pos)
    ids = tuple(f"{i:032x}" for i in range(n))
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, 3] = pos
    adj = np.zeros((n, n), bool)
    adj[0, 1:] = adj[1:, 0] = True
    return NavGraph("scanS", ids, poses, np.ones(n, bool), np.full(n, 1.5), adj, adj)


def test_candidate_angles_follow_the_simulator() -> None:
    g = star_graph()
    north, east, up = candidates(g, g.ids[0], heading=0.0)
    assert north.heading == pytest.approx(0.0) and north.rel_elevation == pytest.approx(0.0)
    assert east.heading == pytest.approx(math.pi / 2)  # clockwise from +y
    assert up.heading == pytest.approx(5 * math.pi / 4) and up.rel_elevation == pytest.approx(math.pi / 4)
    assert east.distance == pytest.approx(3.0)
    # facing east, north is a quarter turn to the left
    north2 = candidates(g, g.ids[0], heading=math.pi / 2)[0]
    assert north2.rel_heading == pytest.approx(-math.pi / 2)
    f = angle_feature(north2.rel_heading, 0.0)
    assert f.shape == (128,) and f[:4] == pytest.approx([-1.0, 0.0, 0.0, 1.0], abs=1e-6)


def test_moving_turns_to_the_candidate_and_stop_ends_the_episode() -> None:
    g = star_graph()
    ep = Episode(1, "scanS", (g.ids[0], g.ids[2]), 0.0, ("go east",), 3.0)
    env = NavEnv(lambda s: g, max_steps=3)
    (agent,) = env.reset([(ep, 0)])
    assert env.teacher(0) == 1  # east is the second candidate (sorted ids)
    env.step([1])
    assert agent.viewpoint == g.ids[2] and agent.heading == pytest.approx(math.pi / 2)
    assert env.teacher(0) == len(env.candidates(0))  # at the goal: STOP
    env.step([len(env.candidates(0))])
    assert agent.done and agent.stopped
    assert env.submission()[0]["trajectory"][-1][0] == g.ids[2]
    with pytest.raises(ValueError, match="1_0: action 9 out of range"):
        env.reset([(ep, 0)])
        env.step([9])


def test_step_limit_ends_without_stop() -> None:
    g = star_graph()
    ep = Episode(1, "scanS", (g.ids[0], g.ids[2]), 0.0, ("go",), 3.0)
    env = NavEnv(lambda s: g, max_steps=2)
    (agent,) = env.reset([(ep, 0)])
    env.step([0])
    env.step([0])
    assert agent.done and not agent.stopped and len(agent.path) == 3


def test_teacher_rollouts_solve_real_val_seen() -> None:
    data = real_data()
    eps = load_split(data.r2r, "val_seen")[:60]
    graphs = GraphCache(data.connectivity)
    env = NavEnv(graphs, max_steps=15)
    env.reset([(e, 0) for e in eps])
    while not all(a.done for a in env.agents):
        env.step([0 if a.done else env.teacher(i) for i, a in enumerate(env.agents)])
    means, _ = evaluate(parse_submission(env.submission(), "teacher"), eps, graphs, allow_missing=True)
    assert means["sr"] == 1.0 and means["spl"] == pytest.approx(1.0) and means["ne"] == 0.0
