"""macca's simulators as PettingZoo ParallelEnvs (gymnasium spaces).

    env = macca.pettingzoo.parallel_env("cn", seed=0)
    obs, infos = env.reset()
    obs, rewards, terminations, truncations, infos = env.step({a: env.action_space(a).sample() for a in env.agents})

Each agent's observation is its true-size observation; its reward is its
individual reward (``infos[agent]["team_reward"]`` holds the team reward). On
SMAC maps actions are ``Discrete`` and ``infos[agent]["action_mask"]`` says which
are available (PettingZoo's convention); allies that died stay in ``agents``
with only the no-op available, as in SMAC, until the battle ends.
"""

from __future__ import annotations

import functools
from typing import Any, Dict, Optional

import numpy as np

try:
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as e:  # pragma: no cover
    raise ImportError("macca.pettingzoo needs pettingzoo and gymnasium: pip install 'macca[pettingzoo]'") from e

from . import Env

__all__ = ["MaccaParallelEnv", "parallel_env"]


class MaccaParallelEnv(ParallelEnv):
    metadata = {"name": "macca_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, name: str, seed: Optional[int] = None, prey: str = "frozen", threads: int = 1) -> None:
        self._seed = 0 if seed is None else int(seed)
        self._env = Env(name, num_envs=1, seed=self._seed, threads=threads, prey=prey, auto_reset=False)
        s = self._env.spec
        self.spec_ = s
        kind = "ally" if s.action_kind == "discrete" else "agent"
        self.possible_agents = [f"{kind}_{i}" for i in range(s.n_agents)]
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.render_mode = None
        self._obs_spaces = {
            a: spaces.Box(-np.inf, np.inf, shape=(s.obs_dims[i],), dtype=np.float32)
            for i, a in enumerate(self.possible_agents)
        }
        if s.action_kind == "discrete":
            self._act_spaces = {a: spaces.Discrete(s.n_actions) for a in self.possible_agents}
        else:
            self._act_spaces = {
                a: spaces.Box(s.action_low, s.action_high, shape=(s.action_dim,), dtype=np.float32)
                for a in self.possible_agents
            }
        self._resets = 0
        self._last_obs: Optional[np.ndarray] = None

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_spaces[agent]

    def state(self) -> np.ndarray:
        return self._env.state()[0]

    def _obs_dict(self, obs: np.ndarray) -> Dict[str, np.ndarray]:
        d = self.spec_.obs_dims
        return {a: obs[0, i, : d[i]].copy() for i, a in enumerate(self.possible_agents) if a in self.agents}

    def _infos(self, team: float = 0.0) -> Dict[str, Dict[str, Any]]:
        infos: Dict[str, Dict[str, Any]] = {a: {"team_reward": team} for a in self.agents}
        if self.spec_.action_kind == "discrete":
            avail = self._env.avail_actions()[0].astype(np.int8)
            for a in self.agents:
                infos[a]["action_mask"] = avail[self._index[a]]
        return infos

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        if seed is not None:
            self._seed, self._resets = int(seed), 0
        obs, _ = self._env.reset(self._seed + self._resets)
        self._resets += 1
        self.agents = list(self.possible_agents)
        return self._obs_dict(obs), self._infos()

    def step(self, actions: Dict[str, Any]):
        if not self.agents:
            raise ValueError("step: the episode has ended; call reset()")
        s = self.spec_
        if s.action_kind == "discrete":
            a = np.zeros((1, s.n_agents), np.int64)
        else:
            a = np.zeros((1, s.n_agents, s.action_dim), np.float32)
        for agent, act in actions.items():
            if agent not in self._index:
                raise ValueError(f"step: unknown agent {agent!r} (expected one of {self.possible_agents})")
            a[0, self._index[agent]] = act
        obs, rew, team, term, trunc, info = self._env.step(a)
        final = info.get("final_obs", obs)
        done_t, done_tr = bool(term[0]), bool(trunc[0])
        obs_d = self._obs_dict(final)
        rewards = {
            ag: float(rew[0, self._index[ag]]) if s.has_individual_rewards else float(team[0]) for ag in self.agents
        }
        terminations = {ag: done_t for ag in self.agents}
        truncations = {ag: done_tr and not done_t for ag in self.agents}
        infos = self._infos(float(team[0]))
        if s.action_kind == "discrete" and "battle_won" in info:
            for ag in self.agents:
                infos[ag]["battle_won"] = bool(info["battle_won"][0])
        if done_t or done_tr:
            self.agents = []
        return obs_d, rewards, terminations, truncations, infos

    def close(self) -> None:
        pass


def parallel_env(name: str, seed: Optional[int] = None, prey: str = "frozen", threads: int = 1) -> MaccaParallelEnv:
    """A PettingZoo ParallelEnv of one environment of ``name`` (``cn``,
    ``cn-sparse``, ``pp``, ``world``, ``smac:2s3z``, ...)."""
    return MaccaParallelEnv(name, seed=seed, prey=prey, threads=threads)
