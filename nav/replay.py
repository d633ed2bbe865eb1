"""Replay: uniform or prioritized buffer, with N-step returns (SPEC §4, paper "Methodology").

``make_replay_buffer(cfg.replay)`` returns a torchrl ``TensorDictReplayBuffer`` (uniform) or
``TensorDictPrioritizedReplayBuffer`` (Schaul et al. 2016; priority = the loss's per-sample
``td_error``) over a ``LazyTensorStorage``. ``NStepWriter`` puts torchrl's ``MultiStepTransform``
(as ``nav.losses.NStepTransform``, which fixes its end flags) in front of it.

Why the N-step transform sits in front of the buffer instead of inside it: ``MultiStepTransform``
keeps the last ``n`` frames of every robot to finish their returns, so it needs the collector's
``[robots, time]`` layout; the PER sampler wants a flat 1-D storage. We run the transform on the
``[robots, time]`` batch and extend the buffer with the flattened result (the same torchrl
transform, one reshape later).
"""

from __future__ import annotations

from omegaconf import DictConfig
from tensordict import TensorDictBase
from torchrl.data import (
    LazyTensorStorage,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)

from nav.losses.nstep import NStepTransform


def validate_replay_cfg(cfg: DictConfig) -> None:
    """Fail fast on values that would only break deep inside torchrl."""
    if int(cfg.size) <= 0:
        raise ValueError(f"replay.size must be a positive integer, got {cfg.size}")
    if not 0.0 <= float(cfg.alpha) <= 1.0:
        raise ValueError(f"replay.alpha must be in [0, 1], got {cfg.alpha}")
    if not 0.0 <= float(cfg.beta) <= 1.0 or not 0.0 <= float(cfg.beta_end) <= 1.0:
        raise ValueError(f"replay.beta / replay.beta_end must be in [0, 1], got {cfg.beta} / {cfg.beta_end}")
    if float(cfg.eps) <= 0.0:
        raise ValueError(f"replay.eps must be > 0, got {cfg.eps}")


def make_replay_buffer(cfg: DictConfig, batch_size: int, device: str = "cpu"):
    """Uniform or prioritized replay over ``LazyTensorStorage(cfg.size)``.

    Samples come back on ``device`` (the learner's), so the loss never waits on a host copy.
    """
    validate_replay_cfg(cfg)
    storage = LazyTensorStorage(int(cfg.size), device="cpu")
    common = dict(storage=storage, batch_size=batch_size, prefetch=0)
    if cfg.prioritized:
        rb = TensorDictPrioritizedReplayBuffer(
            alpha=float(cfg.alpha), beta=float(cfg.beta), eps=float(cfg.eps), priority_key="td_error", **common
        )
    else:
        rb = TensorDictReplayBuffer(**common)
    if device != "cpu":
        rb.append_transform(lambda td: td.to(device, non_blocking=True))
    return rb


def anneal_beta(rb, cfg: DictConfig, frames: int, total_frames: int) -> float:
    """PER importance-sampling exponent, linear from beta to beta_end over training (SPEC §4).

    Computed from the frame count rather than stepped, so a resumed run is on the same schedule.
    """
    if not cfg.prioritized:
        return 1.0
    frac = min(max(frames / max(total_frames, 1), 0.0), 1.0)
    beta = float(cfg.beta) + frac * (float(cfg.beta_end) - float(cfg.beta))
    rb.sampler.beta = beta
    return beta


class NStepWriter:
    """Collector batch ``[robots, T]`` -> N-step transitions -> flat replay (``NStepTransform``).

    Writes ``("next", "reward")`` = sum_{i<k} gamma^i r_{t+i}, ``("next", "observation")`` = s_{t+k} and
    ``steps_to_next_obs`` = k (k < n at an episode end), which the losses turn into gamma^k, and the end
    flags of step t + k - 1 (so a window that reaches a goal/collision does not bootstrap). With
    ``n_steps == 1`` it only flattens. The transform holds back the last ``n`` frames of each robot until
    the next batch completes them. Those pending frames belong to episodes in flight, which a resumed run
    restarts, so they are deliberately not checkpointed (gluing them to a fresh episode would be wrong).
    """

    def __init__(self, rb, n_steps: int, gamma: float):
        self.rb = rb
        self.n_steps = int(n_steps)
        self.transform = NStepTransform(self.n_steps, gamma) if self.n_steps > 1 else None

    def extend(self, data: TensorDictBase) -> int:
        """Add a ``[..., T]`` batch; returns the number of transitions written."""
        data = data.reshape(-1, data.shape[-1])  # [robots, T]: the n-step state is kept per robot
        if self.transform is not None:
            data = self.transform.inv(data)
            if data is None:  # first batch shorter than n: everything is held back
                return 0
        flat = data.reshape(-1)
        for key in ("collector", "_ou_prev_noise", "_ou_steps", ("next", "_ou_prev_noise"), ("next", "_ou_steps")):
            if key in flat.keys(include_nested=True):
                flat = flat.exclude(key)
        self.rb.extend(flat)
        return flat.numel()
