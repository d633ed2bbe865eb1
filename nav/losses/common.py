"""Helpers shared by the distributional losses."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase


def bootstrap_discount(loss, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """(reward [B, 1], discount [B, 1]) with discount = gamma^k * (1 - next.terminated).

    Same rule as torchrl's ``TD0Estimator.value_estimate`` (objectives/value/advantages.py): gamma comes
    from the loss's TD0 value estimator (``loss.make_value_estimator(ValueEstimators.TD0, gamma=...)``) and
    k from "steps_to_next_obs" written by the n-step transform (k = 1 when absent). Truncation bootstraps.
    """
    ve = loss.value_estimator
    reward = tensordict.get(("next", loss.tensor_keys.reward))
    if reward.ndim == tensordict.ndim:
        reward = reward.unsqueeze(-1)
    gamma = ve.gamma.to(reward.device, reward.dtype)
    steps = tensordict.get(ve.tensor_keys.steps_to_next_obs, None)
    if steps is not None:
        gamma = gamma ** steps.reshape(reward.shape).to(reward.dtype)
    terminated = tensordict.get(("next", loss.tensor_keys.terminated), None)
    if terminated is None:
        terminated = tensordict.get(("next", loss.tensor_keys.done))
    not_term = (~terminated.reshape(reward.shape).bool()).to(reward.dtype)
    return reward, gamma * not_term


def actor_preactivation(loss, td: TensorDictBase) -> torch.Tensor:
    """The deterministic actor's pre-tanh output x for ``td``, with the loss's actor parameters; its action is
    exactly tanh(x) (``nav.models.DeterministicActorNet``: forward = tanh(preactivation))."""
    with loss.actor_network_params.to_module(loss.actor_network, preserve_module_state=False):
        return loss.actor_network.module.preactivation(*(td.get(k) for k in loss.actor_in_keys))


def preact_penalty(loss, tensordict: TensorDictBase, weights, pre: torch.Tensor | None = None) -> torch.Tensor:
    """``loss.preact_l2 * ||x||^2`` of a deterministic actor's pre-tanh output x, reduced like the actor loss.

    Why: the actor maximises Q(s, tanh(x)); wherever the critic's dQ/da is still positive at the box edge, x
    grows without bound, tanh saturates and its gradient vanishes, so the actor can no longer move even when
    the critic later prefers another action. Measured on S1 (PDDRL-P, paper budget): without it the policy ended
    at a = (1, 1) for every input (full speed, full turn: circles; 0 % success) while its critic rated driving
    straight at the goal 3x higher; with preact_l2 = 1e-3 it reached 100 %. ``pre``: x if the caller already
    computed it (``actor_preactivation``), else one more actor forward here.
    """
    if pre is None:
        pre = actor_preactivation(loss, tensordict.select(*loss.actor_in_keys, strict=False).detach())
    return loss._reduce_loss(loss.preact_l2 * pre.pow(2).sum(-1), tensordict=tensordict, weights=weights)
