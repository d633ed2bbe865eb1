"""Networks, exploration and evaluation modes (SPEC §4; paper §III-C)."""

from __future__ import annotations

import pytest
import torch
from agent_cfg import load_cfg  # tests/agent_cfg.py
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from nav.agents import make_agent
from nav.exploration import make_ou_module
from nav.models import GaussianActorNet, make_quantile_critic, quantile_fractions


def spec(batch=()):
    shape = (*batch, 2)
    return Bounded(-torch.ones(shape), torch.ones(shape), shape)


def obs_td(n, scale=1.0, is_init=True):
    return TensorDict(
        {"observation": torch.randn(n, 26) * scale, "is_init": torch.full((n, 1), is_init, dtype=torch.bool)}, [n]
    )


def linear_layers(module):
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


@pytest.mark.parametrize("algo", ["ddpg", "sac", "pddrl", "pdsrl"])
def test_paper_architecture_and_output_shapes(algo):
    agent = make_agent(load_cfg(algo), spec((4,)))
    loss = agent.loss_module
    critic_params = loss.value_network_params if algo in ("ddpg", "pddrl") else loss.qvalue_network_params
    # 3 hidden layers of 256 -> 4 Linear layers: 26(+2) -> 256 -> 256 -> 256 -> out
    actor_w = [v for k, v in loss.actor_network_params.items(True, True) if k[-1] == "weight"]
    critic_w = [v for k, v in critic_params.items(True, True) if k[-1] == "weight"]
    assert [tuple(w.shape[-2:]) for w in actor_w][:3] == [(256, 26), (256, 256), (256, 256)]
    assert [tuple(w.shape[-2:]) for w in critic_w][:3] == [(256, 28), (256, 256), (256, 256)]
    out_dim = {"ddpg": 1, "sac": 1, "pddrl": 51, "pdsrl": 51}[algo]
    assert critic_w[-1].shape[-2] == out_dim
    assert actor_w[-1].shape[-2] == (2 if algo in ("ddpg", "pddrl") else 4)  # mu, or (loc, log-std)
    if algo in ("sac", "pdsrl"):
        assert critic_w[0].shape[0] == 2  # twin critics stacked (vmapped)
    acts = [m for m in agent.policy_eval.modules() if isinstance(m, nn.ReLU)]
    assert len(acts) == 3


@pytest.mark.parametrize("algo", ["ddpg", "sac", "pddrl", "pdsrl"])
def test_actions_bounded_and_eval_deterministic(algo):
    torch.manual_seed(0)
    agent = make_agent(load_cfg(algo, hidden=[32, 32]), spec((7,)))
    td = obs_td(7, scale=1e3)  # huge inputs: tanh must still bound the action
    a_eval1 = agent.policy_eval(td.clone())["action"]
    a_eval2 = agent.policy_eval(td.clone())["action"]
    assert a_eval1.shape == (7, 2)
    assert torch.equal(a_eval1, a_eval2)
    a_exp = agent.policy_explore(td.clone())["action"]
    assert (a_exp.abs() <= 1).all() and (a_eval1.abs() <= 1).all()
    td = obs_td(7)
    a_eval = agent.policy_eval(td.clone())["action"]
    assert not torch.allclose(agent.policy_explore(td.clone())["action"], a_eval)  # exploration adds noise
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(agent.policy_explore(td.clone())["action"], a_eval)


def test_gaussian_actor_log_std_bounds():
    net = GaussianActorNet(26, 2, [16], log_std_min=-5.0, log_std_max=2.0)
    with torch.no_grad():
        net.net[-1].bias[2:] = 1e4
        _, hi = net(torch.zeros(3, 26))
        net.net[-1].bias[2:] = -1e4
        _, lo = net(torch.zeros(3, 26))
    torch.testing.assert_close(hi.log(), torch.full_like(hi, 2.0))
    torch.testing.assert_close(lo.log(), torch.full_like(lo, -5.0))


@pytest.mark.parametrize("head", ["direct", "cosine"])
def test_quantile_critic_heads(head):
    critic = make_quantile_critic(26, 2, [32, 32], 51, head=head)
    td = TensorDict({"observation": torch.randn(5, 26), "action": torch.rand(5, 2)}, [5])
    assert critic(td)["state_action_value"].shape == (5, 51)
    taus = quantile_fractions(51)
    torch.testing.assert_close(taus[:2], torch.tensor([1 / 102, 3 / 102]))
    assert taus[-1].item() == pytest.approx(101 / 102)


def test_ou_noise_resets_only_where_is_init():
    torch.manual_seed(0)
    ou = make_ou_module(spec((4,)), theta=0.15, sigma=0.3)
    n = 4
    td = TensorDict({"action": torch.zeros(n, 2), "is_init": torch.ones(n, 1, dtype=torch.bool)}, [n])
    for _ in range(20):  # build up noise in every robot
        td = ou(td)
        td["is_init"] = torch.zeros(n, 1, dtype=torch.bool)
        td["action"] = torch.zeros(n, 2)
    noise_before = td["_ou_prev_noise"].clone()
    steps_before = td["_ou_steps"].clone()
    assert (noise_before.abs() > 0).all() and (steps_before == 20).all()
    td["is_init"] = torch.tensor([[False], [True], [False], [False]])
    torch.manual_seed(1)
    eps = torch.randn(n, 2)  # the draw the module is about to make
    torch.manual_seed(1)
    td = ou(td)
    noise = td["_ou_prev_noise"]
    theta, sigma = 0.15, 0.3
    expected = noise_before * (1 - theta) + sigma * eps  # dt = 1
    expected[1] = sigma * eps[1]  # the reset robot starts from 0
    torch.testing.assert_close(noise, expected)
    assert td["_ou_steps"].tolist() == [21, 1, 21, 21]
    torch.testing.assert_close(td["action"], noise.clamp(-1, 1))  # action = mu + noise, projected onto the spec


def test_ou_stationary_std_per_robot():
    """x <- (1 - theta) x + sigma eps: stationary std = sigma / sqrt(1 - (1 - theta)^2) ~= 0.527."""
    torch.manual_seed(0)
    ou = make_ou_module(spec(), theta=0.15, sigma=0.3)
    n = 4000
    td = TensorDict({"action": torch.zeros(n, 2), "is_init": torch.ones(n, 1, dtype=torch.bool)}, [n])
    for _ in range(60):
        td = ou(td)
        td["is_init"] = torch.zeros(n, 1, dtype=torch.bool)
    std = td["_ou_prev_noise"].std().item()
    assert std == pytest.approx(0.3 / (1 - 0.85**2) ** 0.5, rel=0.05)
    # robots are independent: the correlation between two robots' noise is ~0
    x = td["_ou_prev_noise"][:, 0]
    assert abs(torch.corrcoef(torch.stack([x[: n // 2], x[n // 2 :]]))[0, 1].item()) < 0.1


@pytest.mark.parametrize("algo", ["ddpg", "sac", "pddrl", "pdsrl"])
def test_policies_share_weights_with_the_loss(algo):
    """An update must change what the collector's and the evaluator's policies do (no stale copies)."""
    from nav.agents import update

    torch.manual_seed(0)
    agent = make_agent(load_cfg(algo, hidden=[16]), spec())
    td = obs_td(5)
    before = agent.policy_eval(td.clone())["action"].clone()
    B = 8
    batch = TensorDict(
        {
            "observation": torch.randn(B, 26),
            "action": torch.rand(B, 2) * 2 - 1,
            "next": {
                "observation": torch.randn(B, 26),
                "reward": torch.randn(B, 1),
                "terminated": torch.zeros(B, 1, dtype=torch.bool),
                "truncated": torch.zeros(B, 1, dtype=torch.bool),
                "done": torch.zeros(B, 1, dtype=torch.bool),
            },
        },
        [B],
    )
    for _ in range(3):
        update(agent, batch)
    after = agent.policy_eval(td.clone())["action"]
    assert not torch.allclose(before, after)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(agent.policy_explore(td.clone())["action"], after)
