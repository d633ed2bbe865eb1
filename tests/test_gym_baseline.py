"""experiments/gym_baseline.py: the learners on a Gymnasium-API task.

The learning test is a one-step contextual bandit on a [-2, 2] action box with a known optimum, a* = 1.5: reward
-|a - 1.5| whatever the observation (a kink, so the critic's slope points at the optimum from either side). A working
learner ends with its deterministic action within 0.2 of 1.5 on every observation; a broken one does not: with its
learning rates at 0, or with the reward's sign flipped (it then goes to -2). 1.5 lies outside tanh's [-1, 1], so a
learner whose actor is not mapped onto the action box fails too (tests/test_action_bounds.py checks the map itself).
Small nets and 1 000 updates: seconds per learner on one thread. Not a timing test.
"""

from __future__ import annotations

import json
import logging

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from experiments import gym_baseline

OPTIMUM = 1.5


class Bandit(gym.Env):
    """One step per episode: obs ~ U(-1, 1)^2, reward -sign * |a - 1.5|, then terminated."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.Box(-2.0, 2.0, (1,), np.float32)

    def __init__(self, sign: float = 1.0):
        self.sign = sign
        self.obs = np.zeros(2, np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self.obs, {}

    def step(self, action):
        reward = -self.sign * abs(float(action[0]) - OPTIMUM)
        return self.obs, reward, True, False, {}


SMALL = ["agent.hidden=[64, 64]", "optim.lr=1e-3", "optim.batch_size=64", "optim.compile=false",
         "optim.precision=fp32", "collector.init_random_frames=200"]
PER_ALGO = {
    "ddpg": [],
    "sac": ["agent.alpha_init=0.1"],
    "pddrl": ["agent.v_min=-4.0", "agent.v_max=1.0"],  # the bandit's returns: [-3.5, 0]
    "pdsrl": ["agent.alpha_init=0.1", "agent.num_quantiles=21"],
}


def learned_actions(agent, n: int = 256) -> torch.Tensor:
    obs = torch.rand(n, 2, generator=torch.Generator().manual_seed(7)) * 2 - 1
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return agent.policy_eval(TensorDict({"observation": obs}, [n]))["action"][:, 0]


def train_bandit(algo: str, extra=(), sign: float = 1.0, frames: int = 1200, seed: int = 0):
    cfg = gym_baseline.load_config(algo, False, [*SMALL, *PER_ALGO[algo], *extra])
    out = gym_baseline.run(lambda: Bandit(sign), cfg, frames=frames, seed=seed, eval_episodes=16, eval_every=0,
                           progress=False, desc=f"{algo}/bandit")
    return out, learned_actions(out["_agent"])


@pytest.mark.parametrize("algo", list(PER_ALGO))
def test_working_learner_finds_the_bandits_optimum(algo):
    out, a = train_bandit(algo)
    assert out["updates"] == 1200 - 200 + 1 and out["nonfinite_updates"] == 0
    assert (a - OPTIMUM).abs().max() < 0.2, (algo, a.min().item(), a.max().item())
    assert out["final_return"] > -0.1, out["final_return"]  # the mean of -|a - 1.5| on the fixed start states


@pytest.mark.parametrize("algo", ["ddpg", "sac"])
def test_broken_learners_do_not(algo):
    """The same runs with the gradient steps disabled (lr 0) or the reward's sign flipped miss the optimum."""
    _, frozen = train_bandit(algo, ["optim.lr=0.0"], frames=400)
    assert (frozen - OPTIMUM).abs().min() > 1.0  # it stays at its initial ~0
    out, flipped = train_bandit(algo, sign=-1.0, frames=600)
    assert (flipped - OPTIMUM).abs().min() > 1.0, flipped  # it learns the worst action instead, towards -2
    assert out["final_return"] > 0  # (it maximises the flipped reward: the pipeline itself works)


def test_cli_prints_the_json_line_last(capsys):
    """A tiny Pendulum-v1 run through main(): a progress bar on stderr, the JSON result as the last stdout line,
    PDDRL's support from Acme's rule, the actions' box [-2, 2]."""
    args = ["--task", "Pendulum-v1", "--agent", "pddrl", "--frames", "300", "--eval-episodes", "1", "--eval-every",
            "150", "agent.hidden=[16]", "optim.batch_size=32", "optim.compile=false", "collector.init_random_frames=100"]
    result = gym_baseline.main(args)
    assert logging.getLogger("torchrl").getEffectiveLevel() >= logging.WARNING  # no INFO line on stdout
    out = capsys.readouterr().out.strip().splitlines()
    line = json.loads(out[-1])
    assert line == json.loads(json.dumps(result))
    for key in ("final_return", "frames", "updates_per_s", "final_return_std", "evals", "reference"):
        assert key in line
    assert line["frames"] == 300 and line["updates"] == 201 and line["updates_per_s"] > 0
    assert [e[0] for e in line["evals"]] == [150, 300]
    assert line["config"]["v_range"] == pytest.approx([-(np.pi**2 + 6.4 + 0.004) / 0.01, 0.0])
    assert line["reference"]["algo"] == "ddpg" and line["reference"]["mean"] == pytest.approx(-152.099)


@pytest.mark.parametrize("task", ["CartPole-v1", "NoSuchTask-v0"])
def test_refuses_a_task_it_cannot_run_in_one_line(task, capsys):
    with pytest.raises(SystemExit) as e:
        gym_baseline.main(["--task", task, "--frames", "10"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gym_baseline: ") and task in err[0]
    if task == "CartPole-v1":
        assert "Discrete" in err[0] and "Box" in err[0]


def test_config_overrides_are_typed():
    cfg = gym_baseline.load_config("sac", True, ["agent.hidden=[8, 8]", "optim.lr=1e-3", "agent.target_entropy=-0.5"])
    assert OmegaConf.to_container(cfg.agent.hidden) == [8, 8] and cfg.optim.lr == 1e-3
    assert cfg.optim.lr_actor == 1e-3  # the ${optim.lr} interpolation follows the override
    assert cfg.agent.target_entropy == -0.5 and cfg.replay.prioritized is True
