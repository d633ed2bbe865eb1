"""Parallel collection (paper: four agents feeding one replay) and the evaluation agent (the fifth).

``make_collector`` builds a torchrl ``MultiSyncCollector`` with ``collector.num_workers`` worker
processes, each stepping a batched ``NavEnv`` of ``collector.envs_per_worker`` robots. Workers are
seeded ``seed + i`` inside their own process (env goals and torch sampling), so runs are reproducible
and workers differ — the authors seeded only the parent process (SPEC §7).
"""

from __future__ import annotations

from functools import partial

import torch
from omegaconf import DictConfig
from torchrl.collectors import MultiSyncCollector
from torchrl.envs import Compose, InitTracker, RewardSum, TransformedEnv
from torchrl.weight_update import SharedMemWeightSyncScheme

from nav.collectors.evaluation import EvalAgent

__all__ = ["EvalAgent", "env_knobs", "make_collector", "make_train_env"]


def env_knobs(cfg: DictConfig) -> dict:
    """``cfg.env`` (Hydra) -> keyword arguments of ``nav.envs.make_env``."""
    e = cfg.env
    return dict(
        max_steps=int(e.max_steps),
        goal_radius=float(e.goal_radius),
        collision_range=float(e.collision_range),
        w_range=(-float(e.w_max), float(e.w_max)),
        range_noise_std=float(e.range_noise_std),
        beam_dropout=float(e.beam_dropout),
        action_delay=int(e.action_delay),
        velocity_scale=float(e.velocity_scale),
        after_goal=str(e.get("after_goal", "start")),
    )


def make_train_env(scenario: str, num_envs: int, seed: int, knobs: dict):
    """One worker's env: batched NavEnv + InitTracker (``is_init`` resets OU noise) + RewardSum.

    Runs inside the worker process (spawn), which is why it also seeds that process's torch RNG.
    """
    from nav.envs import make_env

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    env = make_env(scenario, num_envs=num_envs, device="cpu", seed=seed, **knobs)
    return TransformedEnv(env, Compose(InitTracker(), RewardSum()))


def make_collector(cfg: DictConfig, policy, total_frames: int, seed: int) -> MultiSyncCollector:
    """``MultiSyncCollector`` over ``num_workers`` batched envs; batches come back ``[workers, robots, T]``."""
    c = cfg.collector
    workers, per_worker = int(c.num_workers), int(c.envs_per_worker)
    robots = workers * per_worker
    fpb = int(c.frames_per_batch)
    if workers < 1 or per_worker < 1:
        raise ValueError(f"collector.num_workers and collector.envs_per_worker must be >= 1, got {workers}, {per_worker}")
    if fpb % robots:
        raise ValueError(
            f"collector.frames_per_batch={fpb} must be a multiple of num_workers*envs_per_worker={robots}"
        )
    knobs = env_knobs(cfg)
    scenario = str(cfg.scenario.name)
    env_fns = [partial(make_train_env, scenario, per_worker, seed + i, knobs) for i in range(workers)]
    return MultiSyncCollector(
        env_fns,
        policy,
        frames_per_batch=fpb,
        total_frames=int(total_frames),
        init_random_frames=int(c.init_random_frames),
        device="cpu",
        cat_results="stack",
        # torchrl would leave this process max(1, threads - workers) torch threads (1 on 2 cores), but a sync
        # collector's workers sleep while the learner trains: measured 22 -> ~35 PDSRL updates/s here
        num_threads=torch.get_num_threads() if c.get("learner_threads") is None else int(c.learner_threads),
        # workers keep a private copy and see new weights only at update_policy_weights_(): never a
        # half-updated policy (SPEC §8), and runs are reproducible
        weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
    )
