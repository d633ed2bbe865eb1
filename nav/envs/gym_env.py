"""Single-robot gymnasium view of the same navigation core (``NavSim`` with num_envs=1), docs/design.md §1-§2.

Observation: Box(26) float32 (24 ranges, distance to target, heading error), action: Box([-1, 1]^2), or under
``action_map="clip"`` the physical command box v_range x w_range (``nav.envs.knobs.action_box``).
``info`` carries "outcome" (0 running, 1 goal, 2 collision, 3 timeout), "pose" and "target". Truncation at
``max_steps`` (default 500) is done by the core (gymnasium's TimeLimit is not added). ``reset(options=...)``
accepts ``{"start_pose": (x, y, yaw), "target": (x, y)}``; ``reset(seed=s)`` reseeds goals and noise knobs.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from nav.envs.knobs import action_box
from nav.envs.sim import NUM_BEAMS, NavSim


class NavGymEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, scenario="s1", render_mode=None, **knobs):
        self.sim = NavSim(scenario, 1, seed=None, **knobs)
        self.scenario = self.sim.scenario
        rmin, rmax = self.sim.range_min, self.sim.range_max
        low = np.concatenate([np.full(NUM_BEAMS, rmin), [0.0, -np.pi]]).astype(np.float32)
        # distance to target: bounded by any arena we ship (< 10 m); 1000 m keeps user arenas valid
        high = np.concatenate([np.full(NUM_BEAMS, rmax), [1000.0, np.pi]]).astype(np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        low, high = action_box(knobs)
        self.action_space = gym.spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)
        self.render_mode = render_mode

    def _info(self, out):
        return {"outcome": int(out["outcome"][0, 0]), "pose": out["pose"][0].copy(), "target": out["target"][0].copy()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.sim.set_seed(seed)
        options = options or {}
        start = options.get("start_pose")
        target = options.get("target")
        out = self.sim.reset(None, None if start is None else np.asarray(start, np.float64).reshape(1, 3),
                             None if target is None else np.asarray(target, np.float64).reshape(1, 2))
        return out["observation"][0].copy(), self._info(out)

    def step(self, action):
        out = self.sim.step(np.asarray(action, dtype=np.float64).reshape(1, 2))
        return (out["observation"][0].copy(), float(out["reward"][0, 0]), bool(out["terminated"][0, 0]),
                bool(out["truncated"][0, 0]), self._info(out))
