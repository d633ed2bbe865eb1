"""Env knobs (docs/design.md §1-§2): a config's ``env:`` section -> ``make_env`` keywords, and an env -> the knobs it runs with.

Training (``nav.collectors``, ``nav.train``), the evaluation CLI (``nav.evaluate``) and the export
(``nav.export``) all build envs from a training config; the protocol (``nav.evaluation.protocol``) records what an env
actually ran with. Both directions live here, beside the env, so that none of those modules imports another
to get them (they used to sit in ``nav.collectors``, which made ``nav.evaluate`` and ``nav.collectors``
import each other).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from nav.scenarios import GOAL_CLEARANCE

RANGE_MAX = 3.5  # = nav.envs.sim.RANGE_MAX (not imported: this module stays free of mujoco)

#: the ``make_env`` keywords that define the task a policy sees (``nthread`` is a speed knob, not part of it)
KNOBS = ("max_steps", "goal_radius", "collision_range", "v_range", "w_range", "range_noise_std", "beam_dropout",
         "action_delay", "velocity_scale", "after_goal", "goal_clearance", "action_map", "no_hit_range",
         "body_collision", "goal_rejection")


def setup_name(cfg: Mapping[str, Any]) -> str:
    """The ``setup`` a training config (a DictConfig or its dict) ran under: ``setup.name``, ``paper`` for a config
    written before the setup group existed."""
    return str((cfg.get("setup") or {}).get("name") or "paper")


def env_knobs(cfg) -> dict:
    """``cfg.env`` of a training config (a Hydra ``DictConfig`` or the plain dict a checkpoint stores)
    -> keyword arguments of ``nav.envs.make_env``. ``w_max`` (the config's spelling) becomes
    ``w_range = (-w_max, w_max)``; knobs newer than a config take the values that config ran with
    (``after_goal`` "start", ``v_range`` (-0.12, 0.15), ``action_map`` "affine", no-hit 3.5 m, body collisions and
    rejected goals on)."""
    e = cfg["env"]
    v_range = e.get("v_range") or (-0.12, 0.15)
    return dict(
        max_steps=int(e["max_steps"]),
        v_range=(float(v_range[0]), float(v_range[1])),
        goal_radius=float(e["goal_radius"]),
        collision_range=float(e["collision_range"]),
        w_range=(-float(e["w_max"]), float(e["w_max"])),
        range_noise_std=float(e["range_noise_std"]),
        beam_dropout=float(e["beam_dropout"]),
        action_delay=int(e["action_delay"]),
        velocity_scale=float(e["velocity_scale"]),
        after_goal=str(e.get("after_goal", "start")),
        goal_clearance=float(e.get("goal_clearance", GOAL_CLEARANCE)),  # configs older than the knob: docs/design.md §2's
        action_map=str(e.get("action_map", "affine")),
        no_hit_range=float(e.get("no_hit_range") or RANGE_MAX),
        body_collision=bool(e.get("body_collision", True)),
        goal_rejection=bool(e.get("goal_rejection", True)),
    )


def action_box(knobs: Mapping[str, Any]) -> tuple[tuple[float, float], tuple[float, float]]:
    """(low, high) of the action an env with these ``make_env`` knobs takes: [-1, 1]^2 under ``action_map``
    affine; the physical command box (v_range x w_range, m/s and rad/s) under clip, where the action is the
    command itself (``NavSim``)."""
    if knobs.get("action_map", "affine") == "affine":
        return (-1.0, -1.0), (1.0, 1.0)
    (v0, v1), (w0, w1) = knobs.get("v_range", (-0.12, 0.15)), knobs.get("w_range", (-1.0, 1.0))
    return (float(v0), float(w0)), (float(v1), float(w1))


def train_env_knobs(cfg: Mapping[str, Any]) -> dict:
    """The knobs a checkpoint's policy was trained with (so its actions mean the same at evaluation or
    deployment), from the training config it stores; ``{}`` (the env defaults) when it has no ``env:``."""
    return env_knobs(cfg) if cfg.get("env") else {}


def effective_knobs(env) -> dict:
    """The knobs an env (``NavEnv``, possibly transformed, or a ``NavSim``) actually runs with, JSON-ready.

    Read from the simulator itself rather than from the keywords someone passed, so a record of an evaluation
    says what noise it had even when nobody set one (e.g. ``evaluate_policy("bba", "s1")``: 0.0).
    """
    sim = env
    while not hasattr(sim, "range_noise_std"):
        inner = getattr(sim, "sim", None) or getattr(sim, "base_env", None)
        if inner is None:
            raise TypeError(f"{type(env).__name__} is not a nav env (no NavSim inside)")
        sim = inner
    return {k: list(v) if isinstance(v, tuple) else v for k in KNOBS for v in (getattr(sim, k),)}
