"""Losses of the four learning agents (SPEC §4).

DDPG / SAC: torchrl's ``DDPGLoss`` / ``SACLoss`` configured (``NavDDPGLoss`` only normalises its priority);
PDDRL: ``D4PGLoss`` (categorical critic); PDSRL: ``DSACLoss`` (quantile or Gaussian critic, a ``SACLoss``
subclass). ``NStepTransform`` fixes the end flags of torchrl's ``MultiStepTransform``.
"""

from nav.losses.d4pg import D4PGLoss
from nav.losses.ddpg import NavDDPGLoss
from nav.losses.dsac import DSACLoss, quantile_huber_loss
from nav.losses.nstep import NStepTransform
from nav.losses.projection import categorical_projection

__all__ = [
    "D4PGLoss",
    "DSACLoss",
    "NStepTransform",
    "NavDDPGLoss",
    "categorical_projection",
    "quantile_huber_loss",
]
