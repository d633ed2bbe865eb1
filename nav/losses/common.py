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
