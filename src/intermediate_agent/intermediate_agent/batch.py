"""The intermediate agent over a batch of N copies of the world.

Each copy has its own episode state (steps without motion, the joint actions tried, the tabu memory,
its tie-breaking generator); what an agent learns across episodes (mode `heading`: the crossings and
the hard moves) is shared by every copy. Copy 0 is exactly the single agent of a run with one copy.
The intermediate node and the in-process trainer call, for each observation, `observe` and then
`choose`, copy by copy in the same order.
"""

from __future__ import annotations

import numpy as np

from .params import IntermediateParams
from .registry import make_intermediate_agent


class IntermediateBatch:
    def __init__(self, mode: str, table, params: IntermediateParams = IntermediateParams(), seed: int = 0,
                 copies: int = 1):
        """table: piano_sim's JointActionTable."""
        if copies < 1:
            raise ValueError(f"copies must be at least 1, got {copies}")
        self.agents = [make_intermediate_agent(mode, table, params, seed) for _ in range(copies)]
        first = self.agents[0]
        for c, agent in enumerate(self.agents[1:], start=1):
            agent.rng = np.random.default_rng([seed, 2, c])  # copy 0 keeps the single agent's stream
            if mode == "heading":  # what it learns is the batch's
                agent.crossings, agent.hard = first.crossings, first.hard
        self.corner_actions = np.asarray(table.corner_actions, dtype=np.int64)
        self.last_joint = np.zeros(copies, dtype=np.int64)

    @property
    def agent(self):
        return self.agents[0]

    def observe(self, copy, step, moved, x, y, theta, final, learning) -> None:
        """An observation: start the copies' episodes at step 0, else learn the outcome of the last
        joint action; then, unless the episode ended, the pose of this step."""
        for n, c in enumerate(np.asarray(copy).tolist()):
            agent = self.agents[c]
            if step[n] == 0:
                agent.learning = bool(learning[n])
                agent.begin_episode()
            else:
                agent.observe(int(self.last_joint[c]), bool(moved[n]))
            if not final[n]:
                agent.set_pose(float(x[n]), float(y[n]), float(theta[n]))

    def choose(self, copy, proposals: np.ndarray, direction, theta, final) -> np.ndarray:
        """proposals (N, 4 corners, 4 actions) -> joint actions (N,); 0 for a copy whose episode ended."""
        joints = np.zeros(len(copy), dtype=np.int64)
        for n, c in enumerate(np.asarray(copy).tolist()):
            if final[n]:
                continue
            joints[n] = self.agents[c].choose(proposals[n], float(direction[n]), float(theta[n]))
            self.last_joint[c] = joints[n]
        return joints

    def pushes(self, joints: np.ndarray) -> np.ndarray:
        """(N,) joint actions -> (N, 4) each corner's push."""
        return self.corner_actions[joints]

    def tables(self) -> dict[str, np.ndarray]:
        return self.agent.tables()

    def load_tables(self, tables: dict[str, np.ndarray]) -> None:
        self.agent.load_tables(tables)
        for agent in self.agents[1:]:
            if hasattr(agent, "crossings"):
                agent.crossings, agent.hard = self.agent.crossings, self.agent.hard
