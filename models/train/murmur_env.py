"""PettingZoo ParallelEnv over one murmur episode (the Rust `murmur_sim.BatchEnv`, n_envs = 1).

Observation per agent: the flat features of murmur_agent (float32 [1167], see network.py).
Action per agent: MultiDiscrete([27] + [2] * 32) = (move index into the protocol's ACTIONS,
one link bit per neighbour slot, nearest first); bits past the agent's neighbour count are
ignored, and the number of set bits is the n_c of the communication reward. An agent leaves
`agents` when it arrives or collides (terminated) or times out (truncated); the episode ends
when no agent is left. `infos[agent]` carries `nbr_ids` (agent indices of the observed
neighbours, in slot order), `status` and the reward `terms`.

Training uses BatchEnv directly (many environments, arrays); this wrapper is the standard API
for tools and checks (pettingzoo.test.parallel_api_test).
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

import murmur_sim

STATUS = murmur_sim.STATUS  # index = AgentStatus value


class MurmurParallelEnv(ParallelEnv):
    metadata = {"name": "murmur_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, scenario: str = "free", agents: int = 4, seed: int = 0, max_ticks: int | None = None,
                 radius: float | None = None, speed: float | None = None):
        self.scenario, self.n, self.seed0 = scenario, agents, seed
        self.kw = dict(max_ticks=max_ticks, radius=radius, speed=speed)
        self.possible_agents = [f"agent_{i}" for i in range(agents)]
        self.agents: list[str] = []
        self._obs_space = spaces.Box(-np.inf, np.inf, (murmur_sim.FLAT_LEN,), np.float32)
        self._act_space = spaces.MultiDiscrete([murmur_sim.NUM_ACTIONS] + [2] * murmur_sim.MAX_NEIGHBORS)
        self._env = None
        self._fresh = False  # the binding already restarted into a new episode (tick 0)
        self._obs = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    def _infos(self, o, terms=None):
        infos = {}
        for i, a in enumerate(self.possible_agents):
            c = int(o["nbr_count"][i])
            info = {"nbr_ids": (o["nbr_rows"][i, :c]).copy(), "status": STATUS[int(o["status"][i])]}
            if terms is not None:
                info["terms"] = dict(zip(murmur_sim.REWARD_TERMS, map(float, terms[i])))
            infos[a] = info
        return infos

    def reset(self, seed=None, options=None):
        if self._env is None or seed is not None:
            self._env = murmur_sim.BatchEnv([self.scenario], n_envs=1, agents=self.n,
                                            seed=self.seed0 if seed is None else int(seed), **self.kw)
            o = self._env.observe()
        elif self._fresh:
            o = self._env.observe()
        else:
            o = self._env.reset()
        self._fresh = False
        self._obs = o
        self.agents = self.possible_agents[:]
        obs = {a: o["features"][i].copy() for i, a in enumerate(self.possible_agents)}
        return obs, self._infos(o)

    def step(self, actions):
        o = self._obs
        moves = np.full(self.n, 4, dtype=np.int64)  # stand still for agents without an action
        links = np.zeros(self.n, dtype=np.int64)
        for i, a in enumerate(self.possible_agents):
            if a in actions and a in self.agents:
                act = np.asarray(actions[a], dtype=np.int64)
                moves[i] = act[0]
                links[i] = int(act[1:1 + int(o["nbr_count"][i])].sum())
        live = self.agents[:]
        out = self._env.step(moves, links)
        final = {}
        if out["env_reset"][0]:
            final = {int(r): f for r, f in zip(out["final_rows"], out["final_features"])}
            self._fresh = True
        obs, rew, term, trunc, infos = {}, {}, {}, {}, {}
        all_infos = self._infos(out, out["terms"])
        for i, a in enumerate(self.possible_agents):
            if a not in live:
                continue
            obs[a] = (final[i] if i in final else out["features"][i]).copy()
            rew[a] = float(out["reward"][i])
            st = int(out["outcome"][i])
            term[a] = st in (1, 2)  # arrived, collided
            trunc[a] = st == 3  # timed out
            infos[a] = all_infos[a]
            infos[a]["status"] = STATUS[st]
        self.agents = [a for a in live if not (term[a] or trunc[a])]
        self._obs = out
        return obs, rew, term, trunc, infos

    def close(self):
        self._env = None
