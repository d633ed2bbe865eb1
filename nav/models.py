"""Actor and critic networks for the four learning agents (SPEC §4 "Networks", paper §III-C).

Paper: every network has three fully connected hidden layers of 256 units with ReLU, 26 inputs,
2 outputs; the actor's output goes through tanh so that a in [-1, 1]^2. Sizes come from config
(``cfg.agent.hidden``) so tests can use smaller nets.

Built from TorchRL pieces: ``torchrl.modules.MLP`` (concatenates its inputs, so a critic is
``MLP(observation, action)``), ``TensorDictModule`` / ``ValueOperator`` for keys, and
``ProbabilisticActor`` + ``TanhNormal`` for the stochastic actor, which is what ``SACLoss`` expects.

Heads:
- deterministic actor (DDPG / PDDRL): MLP -> tanh, writes "action".
- tanh-Gaussian actor (SAC / PDSRL): MLP -> (loc, log_std); log_std is squashed smoothly into
  [log_std_min, log_std_max] (default [-5, 2]; the authors' [-20, 200] is a bug, SPEC §7).
- scalar Q critic: MLP(obs, action) -> [.., 1]                   ("state_action_value")
- categorical critic (PDDRL): MLP(obs, action) -> [.., num_atoms] logits ("state_action_value")
- quantile critic (PDSRL): [.., num_quantiles] quantile values at fixed fractions, head
  ``direct`` (the MLP outputs them) or ``cosine`` (IQN cosine tau-embedding, the authors' head).
- Gaussian critic (PDSRL ``variant: gaussian``, DSAC-T): [.., 2] = (mean, std pre-activation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

OBS_KEY = "observation"
ACTION_KEY = "action"


def mlp(in_features: int, out_features: int, hidden: Sequence[int], device=None) -> MLP:
    """3x256 ReLU MLP of the paper (sizes from config); the last layer is linear."""
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden),
        activation_class=nn.ReLU,
        device=device,
    )


def unbatched_action_spec(action_spec, device=None) -> Bounded:
    """Strip the env batch dims ([N, 2] -> [2]) from a Bounded action spec (contract: spec may be batched)."""
    low = torch.as_tensor(action_spec.space.low)
    high = torch.as_tensor(action_spec.space.high)
    act_dim = action_spec.shape[-1]
    low = low.reshape(-1, act_dim)[0]
    high = high.reshape(-1, act_dim)[0]
    return Bounded(low=low, high=high, shape=(act_dim,), dtype=action_spec.dtype, device=device)


class DeterministicActorNet(nn.Module):
    """mu(s) = tanh(MLP(s)) (paper §III-C: tanh output activation)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int], device=None):
        super().__init__()
        self.net = mlp(obs_dim, act_dim, hidden, device)

    def preactivation(self, obs: torch.Tensor) -> torch.Tensor:
        """The MLP output before tanh (for a saturation penalty in the loss)."""
        return self.net(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class GaussianActorNet(nn.Module):
    """MLP(s) -> (loc, scale) of the pre-tanh Gaussian.

    log_std = lo + (hi - lo) * (tanh(x) + 1) / 2 keeps log_std in [lo, hi] with a gradient everywhere
    (the soft bound of CleanRL / Haarnoja's reference code); default [-5, 2] instead of the authors'
    [-20, 200] (SPEC §7).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        log_std_min: float = -5.0,
        log_std_max: float = 2.0,
        device=None,
    ):
        super().__init__()
        self.net = mlp(obs_dim, 2 * act_dim, hidden, device)
        self.log_std_min = float(log_std_min)
        self.log_std_max = float(log_std_max)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, raw = self.net(obs).chunk(2, -1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(raw) + 1.0)
        return loc, log_std.exp()


class TanhMean(nn.Module):
    """Deterministic evaluation action of the tanh-Gaussian actor: tanh(loc) (TanhNormal's deterministic_sample)."""

    def __init__(self, actor_net: GaussianActorNet):
        super().__init__()
        self.actor_net = actor_net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        loc, _ = self.actor_net(obs)
        return torch.tanh(loc)


class CosineQuantileNet(nn.Module):
    """IQN-style quantile head with fixed fractions (Dabney et al. 2018; the authors' DSAC critic, SPEC §4).

    phi(tau)_j = ReLU(sum_i cos(pi i tau) w_ij + b_j), i = 0..n_cos-1; the state-action features are
    multiplied elementwise by phi(tau) and a small MLP maps each product to one quantile value.
    With fixed taus this computes the same function class as the direct head at ~N times the cost.
    """

    def __init__(self, in_features: int, hidden: Sequence[int], taus: torch.Tensor, n_cos: int = 64, device=None):
        super().__init__()
        hidden = list(hidden)
        width = hidden[-1]
        self.trunk = MLP(
            in_features=in_features,
            out_features=width,
            num_cells=hidden[:-1],
            activation_class=nn.ReLU,
            activate_last_layer=True,
            device=device,
        )
        self.embed = nn.Linear(n_cos, width, device=device)
        self.head = MLP(in_features=width, out_features=1, num_cells=[width], activation_class=nn.ReLU, device=device)
        i = torch.arange(n_cos, dtype=torch.float32, device=device)
        self.register_buffer("cos_tau", torch.cos(math.pi * i * taus.to(device).view(-1, 1)))  # [N, n_cos]

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = self.trunk(obs, action)  # [..., W]
        phi = torch.relu(self.embed(self.cos_tau))  # [N, W]
        return self.head(x.unsqueeze(-2) * phi).squeeze(-1)  # [..., N]


def quantile_fractions(num_quantiles: int, device=None) -> torch.Tensor:
    """tau_i = (2i - 1) / (2N), i = 1..N (midpoints; N = 51 gives (2i-1)/102, SPEC §4)."""
    i = torch.arange(1, num_quantiles + 1, dtype=torch.float32, device=device)
    return (2 * i - 1) / (2 * num_quantiles)


def make_deterministic_actor(obs_dim: int, act_dim: int, hidden, device=None) -> TensorDictModule:
    return TensorDictModule(
        DeterministicActorNet(obs_dim, act_dim, hidden, device), in_keys=[OBS_KEY], out_keys=[ACTION_KEY]
    )


def _tanh_bounds(action_spec: Bounded) -> dict:
    """TanhNormal's low/high: plain floats when the box is [-1, 1] (our env's), which spares TanhNormal's
    per-construction tensor checks (two per SAC update); the spec's tensors otherwise."""
    low, high = action_spec.space.low, action_spec.space.high
    if bool((low == -1.0).all()) and bool((high == 1.0).all()):
        return {"low": -1.0, "high": 1.0}
    return {"low": low, "high": high}


def make_gaussian_actor(
    obs_dim: int, action_spec: Bounded, hidden, log_std_min=-5.0, log_std_max=2.0, device=None
) -> tuple[ProbabilisticActor, TensorDictModule]:
    """Returns (stochastic actor for SACLoss / exploration, deterministic tanh(loc) actor sharing its weights)."""
    act_dim = action_spec.shape[-1]
    net = GaussianActorNet(obs_dim, act_dim, hidden, log_std_min, log_std_max, device)
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs=_tanh_bounds(action_spec),
        default_interaction_type="random",
        return_log_prob=False,
    )
    mean_actor = TensorDictModule(TanhMean(net), in_keys=[OBS_KEY], out_keys=[ACTION_KEY])
    return actor, mean_actor


def make_critic(obs_dim: int, act_dim: int, hidden, out_features: int = 1, device=None) -> ValueOperator:
    """Q(s, a) -> [.., out_features] at "state_action_value" (scalar: 1, categorical: num_atoms, quantile: N)."""
    return ValueOperator(
        mlp(obs_dim + act_dim, out_features, hidden, device),
        in_keys=[OBS_KEY, ACTION_KEY],
        out_keys=["state_action_value"],
    )


def make_quantile_critic(
    obs_dim: int, act_dim: int, hidden, num_quantiles: int, head: str = "direct", n_cos: int = 64, device=None
) -> ValueOperator:
    if head == "direct":
        return make_critic(obs_dim, act_dim, hidden, num_quantiles, device)
    if head == "cosine":
        net = CosineQuantileNet(obs_dim + act_dim, hidden, quantile_fractions(num_quantiles), n_cos, device)
        return ValueOperator(net, in_keys=[OBS_KEY, ACTION_KEY], out_keys=["state_action_value"])
    raise ValueError(f"unknown quantile head {head!r}: expected 'direct' or 'cosine'")
