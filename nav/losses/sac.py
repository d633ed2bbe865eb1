"""SAC loss: torchrl's ``SACLoss`` (v2: no V network, twin vmapped critics, auto alpha; SPEC §4) with PER
importance weights on the critic only.

torchrl's ``SACLoss`` weights the actor, critic and alpha losses alike with "priority_weight" (a weighted mean
sum(w l) / sum(w) each). In prioritized replay the weights correct the bias of the TD update's fixed point
(Schaul et al. 2016 §3.4, Alg. 1; D4PG's Alg. 1 weights the critic only), so here loss_qvalue =
mean_i(w_i l_i) with w_i / max_j w_j over the batch, and loss_actor / loss_alpha are plain means
(``nav.losses.common.CriticPriorityWeightMixin``). Everything else is torchrl's.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.objectives import SACLoss

from nav.losses import critics
from nav.losses.common import CriticPriorityWeightMixin


class NavSACLoss(CriticPriorityWeightMixin, SACLoss):
    """torchrl's SACLoss with the PER weights on loss_qvalue only (see the module docstring).

    ``batched_critics=True`` evaluates a plain MLP critic's C copies as batched matmuls with fused bias
    (``nav.losses.critics``) instead of torchrl's vmap; the maths are the same (tested), ``critics_batched`` says
    whether it applied (a critic that is not a plain MLP keeps vmap)."""

    def __init__(self, *args, batched_critics: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        fn = critics.batched_critics(self.qvalue_network) if batched_critics else None
        if fn is not None:
            self._vmap_qnetworkN0 = fn  # what every torchrl critic call of SACLoss (v2) goes through
        self.critics_batched = fn is not None

    def qvalue_v2_loss(self, tensordict: TensorDictBase):
        with self.critic_weighting():  # torchrl's twin-critic loss, reduced as mean(w / max(w) * l)
            return super().qvalue_v2_loss(tensordict)

    # SAC v1 (a V network; make_agent never builds it): its two critic losses are weighted the same way.
    def qvalue_v1_loss(self, tensordict: TensorDictBase):
        with self.critic_weighting():
            return super().qvalue_v1_loss(tensordict)

    def value_loss(self, tensordict: TensorDictBase):
        with self.critic_weighting():
            return super().value_loss(tensordict)
