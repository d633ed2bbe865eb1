"""The evaluation protocol of the paper (SPEC §6), for the BBA and for trained checkpoints.

    python -m nav.evaluate agent=bba scenario=s1
    python -m nav.evaluate checkpoint=outputs/<run dir or .pt> scenario=s3      # scenario may differ from training
    python -m nav.evaluate agent=bba scenario=/path/to/my.xml eval.trials_per_target=3 env.range_noise_std=0.01

Protocol (SPEC §6): 4 targets x ``trials_per_target`` (25 -> 100 trials; the paper's real-robot / Table II
variant is 3 -> 12), scenario start pose, deterministic policy; a trial ends at goal, collision or
``max_steps`` (500). All trials run as ONE batched env (num_envs = trials), reset with explicit
``start_pose``/``target`` and rolled out with ``env.rollout(break_when_all_done=True)``: robots that finished are
frozen (torchrl's partial steps), so every trial's record ends at its first done. With a deterministic policy
and a noise-free env the 25 trials of a target are identical (kept: paper protocol); the realism knobs
(``env.range_noise_std`` ...) make them differ.

Outputs in the run dir (Hydra's, or ``out_dir``): ``trials.csv`` (one row per trial), ``summary.json``
(rates in %, mean path length, mean steps to goal, identity fields read by ``nav.report``),
``trajectories.npz`` (paths + arena, for the report's trajectory figures) and ``eval.rrd`` (rerun recording:
static arena, targets, per trial ``world/trials/<i>/{robot,robot/heading,path,lidar,outcome}`` on timeline
"step"). The last stdout line is the summary as one JSON object.

``evaluate_policy`` is the core, callable from the training loop (periodic evaluation agent).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import time
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

OUTCOMES = {0: "running", 1: "goal", 2: "collision", 3: "timeout"}
CONFIG_FILE = pathlib.Path(__file__).resolve().parent.parent / "configs" / "evaluate.yaml"


# --------------------------------------------------------------------------------------------- core
def _make_env(scenario, num_envs, device, seed, env_knobs):
    from nav.envs import make_env

    return make_env(scenario, num_envs=num_envs, device=device, seed=seed, **env_knobs)


class _BBASpec:
    """'Build the BBA for the env' (with BBAPolicy keyword options, e.g. repeat_last, threshold)."""

    def __init__(self, **kwargs):
        self.kwargs = kwargs


def _first_done(done: torch.Tensor) -> torch.Tensor:
    """[N, T] bool -> index of the first True per row (T-1 when never done)."""
    n, t = done.shape
    idx = torch.arange(t, device=done.device).expand(n, t)
    first = torch.where(done, idx, torch.full_like(idx, t - 1)).amin(-1)
    return first


def evaluate_policy(
    policy,
    scenario,
    trials_per_target: int = 25,
    seed: int = 0,
    device: str = "cpu",
    record=None,
    *,
    out_dir=None,
    meta: dict | None = None,
    record_lidar: str = "per_target",
    env=None,
    num_threads: int | None = 1,
    **env_knobs,
) -> tuple[Any, dict]:
    """Run the SPEC §6 protocol and return ``(trials, summary)``.

    Args:
        policy: a TensorDict policy reading "observation" and writing "action" (e.g. ``Agent.policy_eval``,
            ``nav.bba.BBAPolicy``), or the string ``"bba"`` (built with this env's action ranges).
        scenario: name ("s1".."s4", "extra"), MJCF path or a ``nav.scenarios.Scenario``.
        trials_per_target: trials per target (25 = paper, 3 = the paper's 12-trial variant).
        seed: seeds the env (noise knobs) and torch. The same seed gives the same result.
        record: None (no recording), a path for the ``.rrd`` file, or an ``rr.RecordingStream`` to log into.
        out_dir: if given, write trials.csv, summary.json, trajectories.npz there.
        meta: extra identity fields for summary.json (agent, approach, checkpoint, train_scenario, ...).
        record_lidar: "all" | "per_target" (first trial of each target, default: keeps the file small) | "none".
        env: an already-built batched env with ``num_envs == 4 * trials_per_target`` (reuse across calls).
        num_threads: torch intra-op threads during the rollout (restored afterwards; None = leave as is).
            1 by default: a batch of <= 100 observations gains nothing from threads, and on a loaded machine
            OpenMP spinning made a 3x256 MLP forward 150x slower (37 ms vs 0.2 ms measured on 2 cores).
        **env_knobs: forwarded to ``nav.envs.make_env`` (max_steps, goal_radius, range_noise_std, ...).
    Returns:
        trials: a pandas DataFrame (one row per trial; ``trials.attrs["poses"]`` holds the [N, T+1, 3] paths),
        summary: dict (see module docstring).
    """
    t0 = time.perf_counter()
    if trials_per_target < 1:
        raise ValueError(f"trials_per_target must be >= 1, got {trials_per_target}")
    torch.manual_seed(seed)
    if env is None:
        from nav.scenarios import load_scenario

        sc = scenario if hasattr(scenario, "obstacles") else load_scenario(scenario)
        n_targets = len(sc.targets)
        num = n_targets * trials_per_target
        env = _make_env(sc if hasattr(scenario, "obstacles") else scenario, num, device, seed, env_knobs)
    num = int(env.batch_size[0])
    sc = env.scenario
    targets = np.asarray(sc.targets, dtype=np.float32).reshape(-1, 2)
    n_targets = len(targets)
    if num != n_targets * trials_per_target:
        raise ValueError(f"env has {num} robots, the protocol needs {n_targets} x {trials_per_target}")
    env.set_seed(seed)

    if isinstance(policy, str):
        if policy.lower() != "bba":
            raise ValueError(f"unknown policy name {policy!r} (only 'bba'; pass a module for learned agents)")
        policy = _BBASpec()
    if isinstance(policy, _BBASpec):  # the BBA is built here, with this env's action ranges
        from nav.bba import make_bba

        policy = make_bba(env, **policy.kwargs)
    if hasattr(policy, "eval"):
        policy.eval()

    target_index = np.repeat(np.arange(n_targets), trials_per_target)
    dev = env.device
    reset_td = TensorDict(
        {
            "start_pose": torch.tensor(sc.start_pose, dtype=torch.float32, device=dev).expand(num, 3).clone(),
            "target": torch.as_tensor(targets[target_index], device=dev),
        },
        batch_size=[num],
        device=dev,
    )
    max_steps = int(getattr(env, "max_steps", env_knobs.get("max_steps", 500)))
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    prev_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(int(num_threads))
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.reset(reset_td)
            data = env.rollout(
                max_steps,
                policy,
                tensordict=td,
                auto_reset=False,
                break_when_any_done=False,
                break_when_all_done=True,
                trust_policy=True,
            )
    finally:
        if num_threads is not None:
            torch.set_num_threads(prev_threads)
    data = data.to("cpu")
    nxt = data["next"]
    done = nxt["done"].reshape(num, -1)
    T = done.shape[1]
    first = _first_done(done)
    ar = torch.arange(num)
    steps = (first + 1).numpy()
    if "outcome" in nxt.keys():
        outcome = nxt["outcome"].reshape(num, T)[ar, first].numpy().astype(np.int64)
    else:  # fallback from reward / terminated (SPEC §2): +200 goal, -20 collision
        term = nxt["terminated"].reshape(num, T)[ar, first]
        rew = nxt["reward"].reshape(num, T)[ar, first]
        outcome = np.where(term.numpy(), np.where(rew.numpy() > 0, 1, 2), 3)
    outcome = np.where(outcome == 0, 3, outcome)  # never finished within the rollout -> timeout
    reward = nxt["reward"].reshape(num, T)
    valid = torch.arange(T).expand(num, T) <= first.unsqueeze(-1)
    returns = (reward * valid).sum(-1).numpy()

    poses = torch.cat([data["pose"][:, :1], nxt["pose"]], 1).numpy().astype(np.float64)  # [N, T+1, 3]
    lidar = torch.cat([data["lidar"][:, :1], nxt["lidar"]], 1).numpy() if "lidar" in data.keys() else None
    pad = np.arange(T + 1)[None, :] > steps[:, None]
    poses[pad] = np.nan
    dxy = np.diff(poses[:, :, :2], axis=1)
    path_length = np.nansum(np.linalg.norm(dxy, axis=-1), axis=1)
    final_xy = poses[ar.numpy(), steps, :2]

    trials = make_trials_frame(targets, target_index, outcome, steps, path_length, returns, final_xy)
    trials.attrs["poses"] = poses
    summary = summarize(trials)
    summary.update(
        {
            "scenario": sc.name,
            "scenario_path": str(sc.xml_path),
            "seed": int(seed),
            "eval_seed": int(seed),
            "trials_per_target": int(trials_per_target),
            "max_steps": max_steps,
            "env": {k: (list(v) if isinstance(v, tuple) else v) for k, v in env_knobs.items()},
        }
    )
    if meta:
        summary.update(meta)
    summary.setdefault("agent", "bba" if type(policy).__name__ == "BBAPolicy" else "policy")
    summary.setdefault("approach", summary["agent"])
    summary["wall_time_s"] = round(time.perf_counter() - t0, 3)

    if record is not None:
        record_rrd(record, sc, trials, poses, lidar, getattr(env, "beam_angles", None), summary, record_lidar)
    if out_dir is not None:
        write_results(out_dir, trials, summary, poses, sc)
    return trials, summary


def make_trials_frame(targets, target_index, outcome, steps, path_length, returns, final_xy):
    """The trials.csv schema: one row per trial (also used by tests to build fake sweeps)."""
    import pandas as pd

    targets = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
    target_index = np.asarray(target_index, dtype=np.int64)
    outcome = np.asarray(outcome, dtype=np.int64)
    final_xy = np.asarray(final_xy, dtype=np.float64).reshape(-1, 2)
    return pd.DataFrame(
        {
            "trial": np.arange(len(target_index)),
            "target_index": target_index,
            "target_x": targets[target_index, 0],
            "target_y": targets[target_index, 1],
            "outcome": [OUTCOMES[int(o)] for o in outcome],
            "outcome_code": outcome,
            "steps": np.asarray(steps, dtype=np.int64),
            "path_length": np.asarray(path_length, dtype=np.float64),
            "return": np.asarray(returns, dtype=np.float64),
            "final_x": final_xy[:, 0],
            "final_y": final_xy[:, 1],
            "final_distance": np.linalg.norm(final_xy - targets[target_index], axis=-1),
        }
    )


def summarize(trials) -> dict:
    """Aggregate trial rows into the SPEC §6 metrics (rates in %, NaN-free: None when undefined)."""
    n = len(trials)
    codes = trials["outcome_code"].to_numpy()
    goal = codes == 1

    def pct(mask):
        return round(100.0 * float(np.mean(mask)), 6) if n else 0.0

    def mean_or_none(x):
        x = np.asarray(x, dtype=float)
        return float(np.mean(x)) if len(x) else None

    per_target = []
    for k, g in trials.groupby("target_index"):
        c = g["outcome_code"].to_numpy()
        per_target.append(
            {
                "target_index": int(k),
                "target": [float(g["target_x"].iloc[0]), float(g["target_y"].iloc[0])],
                "trials": len(g),
                "success": round(100.0 * float(np.mean(c == 1)), 6),
                "collision": round(100.0 * float(np.mean(c == 2)), 6),
                "timeout": round(100.0 * float(np.mean(c == 3)), 6),
            }
        )
    return {
        "trials": n,
        "success": pct(goal),
        "collision": pct(codes == 2),
        "timeout": pct(codes == 3),
        "mean_path_length": mean_or_none(trials["path_length"].to_numpy()[goal]),
        "mean_path_length_all": mean_or_none(trials["path_length"].to_numpy()),
        "mean_steps_to_goal": mean_or_none(trials["steps"].to_numpy()[goal]),
        "mean_return": mean_or_none(trials["return"].to_numpy()),
        "per_target": per_target,
    }


def write_results(out_dir, trials, summary: dict, poses=None, scenario=None) -> pathlib.Path:
    """Write trials.csv, summary.json and (with poses) trajectories.npz into ``out_dir`` (the layout
    ``nav.report`` reads)."""
    from nav.viz import obstacles_to_arrays

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials.to_csv(out / "trials.csv", index=False)
    tmp = out / ".summary.json.tmp"
    tmp.write_text(json.dumps(_jsonable(summary), indent=2))
    os.replace(tmp, out / "summary.json")
    if poses is not None:
        extra = {}
        if scenario is not None:
            extra = obstacles_to_arrays(scenario)
            extra["targets"] = np.asarray(scenario.targets, dtype=np.float64)
            extra["start_pose"] = np.asarray(scenario.start_pose, dtype=np.float64)
        np.savez_compressed(
            out / "trajectories.npz",
            poses=np.asarray(poses, dtype=np.float32),
            steps=trials["steps"].to_numpy(),
            outcome=trials["outcome_code"].to_numpy(),
            target_index=trials["target_index"].to_numpy(),
            scenario=np.array(str(summary.get("scenario", ""))),
            **extra,
        )
    return out


def record_rrd(record, scenario, trials, poses, lidar, beam_angles, summary, record_lidar="per_target"):
    """Write the rerun recording of an evaluation (dedicated RecordingStream; never the global one)."""
    import rerun as rr

    from nav import viz

    own = not isinstance(record, rr.RecordingStream)
    if own:
        path = pathlib.Path(record)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream("nav_eval", recording_id=f"{summary.get('approach', 'eval')}_{scenario.name}")
        rec.save(str(path))
    else:
        rec = record
    viz.log_arena(rec, scenario)
    n = len(trials)
    steps = trials["steps"].to_numpy()
    codes = trials["outcome_code"].to_numpy()
    lid = None
    if lidar is not None and beam_angles is not None and record_lidar != "none":
        lid = lidar
    if lid is None or record_lidar == "all":
        viz.log_trials(rec, poses, steps, codes, lid, beam_angles)
    else:  # lidar for the first trial of each target only
        first = set(trials.groupby("target_index")["trial"].min().tolist())
        for i in range(n):
            use = i in first
            _log_one(rec, viz, poses, steps, codes, lid if use else None, beam_angles, i)
    for key in ("success", "collision", "timeout"):
        rec.log(f"summary/{key}", rr.Scalars(float(summary[key])), static=True)
    rec.log("summary/text", rr.TextDocument(json.dumps(_jsonable(summary), indent=1)), static=True)
    if own:
        rec.flush()
        rec.disconnect()


def _log_one(rec, viz, poses, steps, codes, lidar, beam_angles, i):
    viz.log_trials(
        rec,
        poses[i : i + 1],
        steps[i : i + 1],
        codes[i : i + 1],
        None if lidar is None else lidar[i : i + 1],
        beam_angles,
        ids=[i],
    )


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, pathlib.Path):
        return str(obj)
    if isinstance(obj, int | float | str | bool) or obj is None:
        return obj
    return str(obj)


# --------------------------------------------------------------------------------------------- checkpoints
def load_eval_policy(checkpoint, device="cpu"):
    """(policy_eval, train cfg, meta) from a run dir or .pt via ``nav.checkpoint.load_policy``.

    Errors are re-raised with the path and the reason (missing file, corrupt file, foreign checkpoint).
    """
    from omegaconf import OmegaConf

    from nav.checkpoint import load_policy, resolve_checkpoint_path

    path = resolve_checkpoint_path(checkpoint)  # CheckpointError (a ValueError) naming the path when missing
    policy, cfg = load_policy(path, device=device)
    cfg_d = OmegaConf.to_container(cfg, resolve=True) if not isinstance(cfg, dict) else cfg
    agent = cfg_d.get("agent", {}) or {}
    run_dir = path.parent.parent if path.parent.name == "checkpoints" else path.parent
    meta = {
        "agent": agent.get("name", "policy"),
        "approach": agent.get("name", "policy"),
        "algo": agent.get("algo"),
        "checkpoint": str(path),
        "run_dir": str(run_dir),
        "train_scenario": str((cfg_d.get("scenario") or {}).get("name")),
        "seed": cfg_d.get("seed"),
    }
    return policy, cfg_d, meta


def _train_env_knobs(cfg_d: dict) -> dict:
    """The env knobs a policy was trained with (so its actions mean the same), from its training config,
    mapped to ``make_env`` keywords by the training part's own ``nav.collectors.env_knobs``."""
    if not cfg_d.get("env"):
        return {}
    from omegaconf import OmegaConf

    from nav.collectors import env_knobs

    return env_knobs(OmegaConf.create(cfg_d))


def _env_overrides(env: dict) -> dict:
    """evaluate.yaml ``env:`` overrides: make_env keywords, plus the training config's ``w_max`` spelling."""
    out = {k: v for k, v in (env or {}).items() if v is not None}
    if "w_max" in out:
        w = float(out.pop("w_max"))
        out["w_range"] = (-w, w)
    for k in ("v_range", "w_range"):
        if k in out:
            out[k] = tuple(float(x) for x in out[k])
    return out


# --------------------------------------------------------------------------------------------- CLI
def _print_summary(summary: dict) -> None:
    def f(x, nd=2):
        return "n/a" if x is None else f"{x:.{nd}f}"

    print(
        f"[nav.evaluate] {summary.get('approach')} on {summary.get('scenario')}: {summary['trials']} trials  "
        f"success {summary['success']:.1f}%  collision {summary['collision']:.1f}%  timeout {summary['timeout']:.1f}%  "
        f"path {f(summary['mean_path_length'])} m  steps-to-goal {f(summary['mean_steps_to_goal'], 1)}"
    )
    for t in summary["per_target"]:
        print(f"  target {t['target_index']} {t['target']}: success {t['success']:.0f}%  collision {t['collision']:.0f}%")


def run(cfg) -> dict:
    """Evaluate according to a composed configs/evaluate.yaml (see ``main``)."""
    from omegaconf import OmegaConf

    c = OmegaConf.to_container(cfg, resolve=True)
    out_dir = c.get("out_dir")
    if out_dir is None:
        try:
            from hydra.core.hydra_config import HydraConfig

            out_dir = HydraConfig.get().runtime.output_dir
        except Exception:
            out_dir = "outputs/eval"
    env_knobs: dict = {}
    if c.get("checkpoint"):
        policy, train_cfg, meta = load_eval_policy(c["checkpoint"], device=c.get("device", "cpu"))
        env_knobs.update(_train_env_knobs(train_cfg))
    else:
        agent = str(c.get("agent") or "bba").lower()
        if agent != "bba":
            raise ValueError(f"agent={agent!r}: only agent=bba runs without a checkpoint; pass checkpoint=<run dir or .pt>")
        bba_kw = dict(c.get("bba") or {})
        policy = _BBASpec(**bba_kw)
        meta = {"agent": "bba", "approach": "bba", "algo": "bba", "checkpoint": None, "train_scenario": None, "bba": bba_kw}
    env_knobs.update(_env_overrides(c.get("env")))
    ev = c.get("eval") or {}
    seed = int(c.get("seed", 0))
    train_seed = meta.get("seed")
    meta["seed"] = int(train_seed) if train_seed is not None else seed  # identifies the run in the report
    record = pathlib.Path(out_dir) / "eval.rrd" if ev.get("record", True) else None
    _, summary = evaluate_policy(
        policy,
        str(c["scenario"]),
        trials_per_target=int(ev.get("trials_per_target", 25)),
        seed=seed,
        device=c.get("device", "cpu"),
        record=record,
        out_dir=out_dir,
        meta=meta,
        record_lidar=str(ev.get("record_lidar", "per_target")),
        **env_knobs,
    )
    summary["eval_seed"] = seed
    summary["out_dir"] = str(out_dir)
    write_summary_only(out_dir, summary)
    _print_summary(summary)
    print(json.dumps(_jsonable({k: v for k, v in summary.items() if k != "per_target"})))
    return summary


def write_summary_only(out_dir, summary):
    p = pathlib.Path(out_dir) / "summary.json"
    p.write_text(json.dumps(_jsonable(summary), indent=2))


def _register_config():
    """configs/evaluate.yaml is the primary config, stored in Hydra's ConfigStore rather than searched in
    configs/: there ``agent`` and ``scenario`` are config groups of training, which would turn
    ``agent=bba`` / ``scenario=/my.xml`` into group overrides. Here they are plain values."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    ConfigStore.instance().store(name="evaluate", node=OmegaConf.load(CONFIG_FILE))
    if not OmegaConf.has_resolver("nav_label"):
        OmegaConf.register_new_resolver("nav_label", _label)
    if not OmegaConf.has_resolver("nav_run_dir"):
        OmegaConf.register_new_resolver("nav_run_dir", lambda out, default: str(out) if out not in (None, "", "None") else default)
    if not OmegaConf.has_resolver("nav_who"):
        OmegaConf.register_new_resolver("nav_who", lambda agent, ckpt: _label(_ckpt_label(ckpt)) if ckpt else _label(agent))


def _label(s) -> str:
    """A path-safe short name: a scenario name, or the stem of an MJCF / checkpoint path."""
    return pathlib.Path(str(s)).stem if s not in (None, "") else "none"


def _ckpt_label(ckpt) -> str:
    p = pathlib.Path(str(ckpt))
    if p.suffix == ".pt":
        p = p.parent.parent if p.parent.name == "checkpoints" else p.parent
    return p.name


def main() -> None:
    import hydra

    _register_config()

    @hydra.main(version_base=None, config_path=None, config_name="evaluate")
    def _app(cfg):
        run(cfg)

    _app()


if __name__ == "__main__":
    main()
