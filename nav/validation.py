"""Validation and preflight of a training config: every bad value is named with its key before anything starts
(``nav.train`` calls ``validate_cfg`` then ``preflight``)."""

from __future__ import annotations

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from nav.agents import ALGOS
from nav.checkpoint import check_keep_policies
from nav.collectors import check_start_method
from nav.envs.sim import AFTER_GOAL
from nav.replay import validate_replay_cfg

#: the algorithms whose policy is a distribution (tanh-Gaussian): their final evaluation also samples it
STOCHASTIC_ALGOS = ("sac", "pdsrl")


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda when present, else cpu. The learner runs there; collection stays on CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda") and not str(name).startswith("cuda:"):
        raise ValueError(f"device={name!r} is not one of auto, cpu, cuda")
    if str(name).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={name!r} requested but CUDA is not available on this machine")
    return torch.device(name)


#: (key, kind, lower bound, inclusive) of every numeric setting checked before anything starts. A bad value is
#: named with its key: it would otherwise fail deep inside a worker, or worse, run and mean nothing
#: (env.max_steps=-1: one-step episodes; env.goal_radius=-1: a goal that can never be reached).
NUMERIC_KEYS: tuple[tuple[str, type, float, bool], ...] = (
    ("seed", int, 0, True),
    ("collector.total_frames", int, 0, False),
    ("collector.frames_per_batch", int, 0, False),
    ("collector.num_workers", int, 1, True),
    ("collector.envs_per_worker", int, 1, True),
    ("collector.init_random_frames", int, 0, True),
    ("optim.batch_size", int, 0, False),
    ("optim.utd_ratio", float, 0, False),
    ("optim.lr", float, 0, False),
    ("optim.max_nonfinite_updates", int, 0, True),
    ("replay.size", int, 0, False),
    ("agent.gamma", float, 0, False),
    ("agent.tau", float, 0, False),
    ("env.max_steps", int, 1, True),
    ("env.goal_radius", float, 0, False),
    ("env.goal_clearance", float, 0, True),
    ("env.collision_range", float, 0, True),
    ("env.w_max", float, 0, False),
    ("env.range_noise_std", float, 0, True),
    ("env.beam_dropout", float, 0, True),
    ("env.action_delay", int, 0, True),
    ("env.velocity_scale", float, 0, False),
    ("eval.every_frames", int, 0, True),
    ("eval.trials_per_target", int, 1, True),
    ("eval.final_trials_per_target", int, 1, True),
    ("checkpoint.every_frames", int, 0, True),
    ("log_every_frames", int, 0, False),
)


def _number(cfg: DictConfig, key: str, kind: type, lo: float, inclusive: bool):
    """The value at ``key`` as ``kind``, or a ValueError naming key and value (3.7 is no integer, 'abc' no number)."""
    value = OmegaConf.select(cfg, key, default=None)
    if value is None:
        return None
    ok_type = not isinstance(value, bool) and (
        isinstance(value, int) or (kind is float and isinstance(value, float)))
    if not ok_type:
        raise ValueError(f"{key}={value!r} must be {'an integer' if kind is int else 'a number'}")
    if not (value >= lo if inclusive else value > lo):
        raise ValueError(f"{key}={value} is out of range: it must be {'>=' if inclusive else '>'} {lo:g}")
    return kind(value)


def validate_cfg(cfg: DictConfig) -> None:
    """Fail fast, naming key and value, on settings that would break deep inside a run or make it meaningless."""
    if cfg.agent.algo not in ALGOS:
        raise ValueError(f"agent.algo={cfg.agent.algo!r} is not one of {ALGOS}")
    values = {key: _number(cfg, key, kind, lo, inc) for key, kind, lo, inc in NUMERIC_KEYS}
    for key in ("agent.gamma", "agent.tau", "env.beam_dropout"):
        if values[key] is not None and values[key] > 1:
            raise ValueError(f"{key}={values[key]} is out of range: it must be <= 1")
    if values["replay.size"] < values["optim.batch_size"]:
        raise ValueError(f"replay.size={values['replay.size']} is smaller than optim.batch_size="
                         f"{values['optim.batch_size']}: no batch could ever be sampled")
    robots = values["collector.num_workers"] * values["collector.envs_per_worker"]
    if values["collector.frames_per_batch"] % robots:
        raise ValueError(f"collector.frames_per_batch={values['collector.frames_per_batch']} must be a multiple "
                         f"of collector.num_workers*collector.envs_per_worker={robots}")
    threads = cfg.collector.get("learner_threads")
    if threads is not None and threads != "auto" and (
            isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"collector.learner_threads={threads!r} must be auto, null or an integer >= 1")
    check_start_method(cfg.collector.get("start_method", "forkserver"))
    check_keep_policies(cfg.eval.get("keep_policies", "best"))
    check_setup_keys(cfg)
    validate_replay_cfg(cfg.replay)
    check_replay_owner(cfg)
    if cfg.env.get("after_goal", "start") not in AFTER_GOAL:
        raise ValueError(f"env.after_goal={cfg.env.after_goal!r} is not one of {', '.join(AFTER_GOAL)}")
    if cfg.logger.backend not in ("csv", "tensorboard", "rerun", "none"):
        raise ValueError(f"logger.backend={cfg.logger.backend!r} is not one of csv, tensorboard, rerun, none")


def check_setup_keys(cfg: DictConfig) -> None:
    """The keys of ``configs/setup/`` that only work together (nav.agents reads them), named when they do not."""
    from nav.agents import ACTOR_INITS, BOOTSTRAPS, EVAL_ACTORS
    from nav.envs.sim import ACTION_MAPS

    a, e = cfg.agent, cfg.env
    choices = (("agent.bootstrap", a.get("bootstrap", "gamma_n"), BOOTSTRAPS),
               ("agent.actor_init", a.get("actor_init", "default"), ACTOR_INITS),
               ("agent.next_action", a.get("next_action", "online"), EVAL_ACTORS),
               ("eval.actor", cfg.eval.get("actor", "online"), EVAL_ACTORS),
               ("env.action_map", e.get("action_map", "affine"), ACTION_MAPS))
    for key, value, allowed in choices:
        if value not in allowed:
            raise ValueError(f"{key}={value!r} is not one of {', '.join(allowed)}")
    v_range = e.get("v_range") or (-0.12, 0.15)
    if len(v_range) != 2 or not float(v_range[0]) < float(v_range[1]):
        raise ValueError(f"env.v_range={list(v_range)} must be [low, high] with low < high (m/s)")
    if e.get("no_hit_range") is not None and not 0.12 <= float(e.no_hit_range) <= 3.5:
        raise ValueError(f"env.no_hit_range={e.no_hit_range} must lie in [0.12, 3.5] m (the lidar's range)")
    sac_family = a.algo in STOCHASTIC_ALGOS
    has_target = bool(a.get("target_actor", False)) if sac_family else bool(a.get("delay_actor", True))
    needs = "agent.target_actor=true" if sac_family else "agent.delay_actor=true"
    if not has_target and (cfg.eval.get("actor", "online") == "target" or cfg.eval.get("final_both_actors", False)):
        raise ValueError(f"eval.actor=target (or eval.final_both_actors=true) needs a target actor: set {needs}")
    if cfg.eval.get("final_best", False) and (cfg.eval.get("keep_policies", "best") == "none"
                                              or not int(cfg.eval.every_frames)):
        raise ValueError("eval.final_best=true evaluates the best periodic snapshot: it needs eval.every_frames > 0 "
                         "and eval.keep_policies best or all")
    if a.algo == "pdsrl" and a.get("next_action", "online") == "target" and not has_target:
        raise ValueError("agent.next_action=target needs a target actor: set agent.target_actor=true")


def check_replay_owner(cfg: DictConfig, replay_choice: str | None = None) -> None:
    """The approach owns the replay choice: the -P agents (``agent=pdsrl_p``) are the prioritized-replay ones, the
    others uniform (paper Table I). ``replay.prioritized`` that contradicts ``agent.name``, or a ``replay=`` group
    chosen on the command line (``replay_choice``) that the agent overrides, is refused in one line."""
    name = str(cfg.agent.name)
    per = bool(cfg.replay.prioritized)
    base = name.removesuffix("_p")
    if replay_choice is not None and (replay_choice == "prioritized") != per:
        raise ValueError(f"replay={replay_choice} has no effect with agent={name}, which chooses "
                         f"{'prioritized' if per else 'uniform'} replay: use agent={base if per else base + '_p'}")
    if name.endswith("_p") != per:
        raise ValueError(f"replay.prioritized={str(per).lower()} contradicts agent={name} (the -P agents use "
                         f"prioritized replay, the others uniform): use agent={base + '_p' if per else base}")


def preflight(cfg: DictConfig, scenario, knobs: dict | None = None) -> None:
    """Build one env in this process and draw training goals, before any worker starts.

    A worker that fails at start-up (say, a goal region with no free space) is reported by torchrl only after
    its timeout; the same failure here is immediate and names its cause.
    """
    from nav.envs.knobs import env_knobs
    from nav.envs.sim import NavSim

    knobs = env_knobs(cfg) if knobs is None else knobs
    sim = NavSim(scenario, num_envs=1, seed=int(cfg.seed), **{k: v for k, v in knobs.items()})
    try:
        sim.sample_goals(np.tile(np.asarray(scenario.start_pose[:2]), (64, 1)))
    except RuntimeError as e:
        raise ValueError(str(e)) from e
