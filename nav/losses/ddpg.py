"""DDPG loss: torchrl's ``DDPGLoss`` configured for the paper (SPEC §4), priority normalised to |delta|.

torchrl 0.15's ``DDPGLoss.loss_value`` writes td_error = (Q - y)^2 while ``SACLoss`` writes |Q - y|; PER
priorities are p_i = |delta_i| (Schaul et al. 2016), so this subclass rewrites the entry as |Q - y| to make
the PER exponent alpha mean the same for every agent. Everything else (TD0 target with gamma^k from
"steps_to_next_obs", target actor and critic, weighted mean with "priority_weight") is torchrl's.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.objectives import DDPGLoss

from nav.losses.common import preact_penalty


class NavDDPGLoss(DDPGLoss):
    """torchrl's DDPGLoss + |delta| priorities + an optional pre-tanh penalty on the actor (``preact_l2``)."""

    def __init__(self, *args, preact_l2: float = 0.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.preact_l2 = float(preact_l2)

    def loss_actor(self, tensordict: TensorDictBase):
        loss_actor, metadata = super().loss_actor(tensordict)
        if self.preact_l2 > 0:  # keeps tanh out of saturation (nav.losses.common.preact_penalty)
            loss_actor = loss_actor + preact_penalty(self, tensordict, self._maybe_get_priority_weight(tensordict))
        return loss_actor, metadata

    def loss_value(self, tensordict: TensorDictBase):
        loss_value, metadata = super().loss_value(tensordict)
        td_error = tensordict.get(self.tensor_keys.priority).sqrt()  # torchrl wrote (pred - target)^2
        tensordict.set(self.tensor_keys.priority, td_error)
        metadata["td_error"] = td_error
        return loss_value, metadata
