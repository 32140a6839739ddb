"""A batched navigation environment over the connectivity graphs (no simulator binary).

State per agent: (scan, viewpoint, heading, elevation). The action space is panoramic, as in
R2R-EnvDrop / Recurrent-VLN-BERT: at each step the agent picks one navigable neighbour (it turns
to face it and moves there) or STOP. A candidate's heading and elevation are computed as the
Matterport3D simulator does: absolute heading = atan2(dx, dy), clockwise from world +y; elevation
= atan2(dz, |(dx, dy)|); both relative to the agent's current heading and elevation. The angle
feature is [sin h, cos h, sin e, cos e] repeated 32 times (128-d). The teacher action is the next
viewpoint on the shortest path from the agent's viewpoint to the goal, STOP at the goal.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from vln3d.data.connectivity import NavGraph
from vln3d.data.geometry import normalize_angle
from vln3d.data.r2r import Episode


@dataclass(frozen=True)
class Candidate:
    viewpoint: str
    heading: float  # absolute, radians in [0, 2 pi)
    rel_heading: float  # relative to the agent, [-pi, pi)
    rel_elevation: float
    distance: float


def candidates(graph: NavGraph, vp: str, heading: float, elevation: float = 0.0) -> list[Candidate]:
    """Navigable neighbours of ``vp`` sorted by viewpoint id, with simulator-style angles."""
    here = graph.position(vp)
    out = []
    for n in sorted(graph.neighbors(vp)):
        d = graph.position(n) - here
        absolute = math.atan2(d[0], d[1]) % (2 * math.pi)
        elev = math.atan2(d[2], math.hypot(d[0], d[1]))
        out.append(Candidate(n, absolute, normalize_angle(absolute - heading), normalize_angle(elev - elevation),
                             float(np.linalg.norm(d))))
    return out


@dataclass
class Agent:
    """One episode in progress."""

    episode: Episode
    instr_index: int
    graph: NavGraph
    viewpoint: str
    heading: float
    elevation: float = 0.0
    path: list[str] = field(default_factory=list)
    trajectory: list[list] = field(default_factory=list)  # [viewpoint, heading, elevation] per step
    done: bool = False
    stopped: bool = False  # chose STOP (rather than running out of steps)

    @property
    def instr_id(self) -> str:
        return f"{self.episode.path_id}_{self.instr_index}"

    @property
    def goal(self) -> str:
        return self.episode.path[-1]


class NavEnv:
    """Runs a batch of episodes; ``step(actions)`` with one action per agent (candidate index,
    ``len(candidates)`` = STOP, ignored once the agent is done)."""

    def __init__(self, graph_of: Callable[[str], NavGraph], max_steps: int = 15) -> None:
        self.graph_of = graph_of
        self.max_steps = max_steps
        self.agents: list[Agent] = []
        self.t = 0

    def reset(self, batch: Sequence[tuple[Episode, int]]) -> list[Agent]:
        """Start each (episode, instruction index) at the episode's start and heading."""
        self.t = 0
        self.agents = []
        for ep, k in batch:
            g = self.graph_of(ep.scan)
            a = Agent(ep, k, g, ep.path[0], ep.heading % (2 * math.pi))
            a.path.append(a.viewpoint)
            a.trajectory.append([a.viewpoint, a.heading, a.elevation])
            self.agents.append(a)
        return self.agents

    def candidates(self, i: int) -> list[Candidate]:
        a = self.agents[i]
        return candidates(a.graph, a.viewpoint, a.heading, a.elevation)

    def teacher(self, i: int, cands: Sequence[Candidate] | None = None) -> int:
        """Index of the shortest-path next viewpoint among the candidates; STOP at the goal."""
        a = self.agents[i]
        cands = self.candidates(i) if cands is None else cands
        if a.viewpoint == a.goal:
            return len(cands)
        g = a.graph
        goal = g.index[a.goal]
        to_goal = [c.distance + g.distances[g.index[c.viewpoint], goal] for c in cands]
        if not cands or not np.isfinite(min(to_goal)):
            raise ValueError(f"{a.instr_id}: the goal {a.goal} cannot be reached from {a.viewpoint}")
        return int(np.argmin(to_goal))  # on the shortest path (the first such candidate on ties)

    def step(self, actions: Sequence[int], cands: Sequence[Sequence[Candidate]] | None = None) -> list[bool]:
        """Apply one action per agent; returns which agents are done afterwards."""
        self.t += 1
        for i, (a, act) in enumerate(zip(self.agents, actions, strict=True)):
            if a.done:
                continue
            cs = self.candidates(i) if cands is None else cands[i]
            if act < 0 or act > len(cs):
                raise ValueError(f"{a.instr_id}: action {act} out of range (0..{len(cs)}, {len(cs)} = STOP)")
            if act == len(cs):
                a.done = a.stopped = True
                continue
            c = cs[act]
            a.viewpoint, a.heading, a.elevation = c.viewpoint, c.heading, 0.0
            a.path.append(a.viewpoint)
            a.trajectory.append([a.viewpoint, a.heading, a.elevation])
            if self.t >= self.max_steps:
                a.done = True
        return [a.done for a in self.agents]

    def submission(self) -> list[dict]:
        """The agents' trajectories in the official submission format."""
        return [{"instr_id": a.instr_id, "trajectory": a.trajectory} for a in self.agents]
