"""``python -m nav.train agent=pdsrl_p scenario=s3`` — parallel off-policy training (the paper's main job).

The loop (modelled on torchrl's sota-implementations/sac):

    collect (4 workers x batched env) -> N-step -> replay.extend
    -> utd_ratio x frames updates (sample, loss, optimiser steps, SoftUpdate, PER priorities)
    -> weight sync to the workers -> log / evaluate (5th agent, background) / checkpoint

Outputs in the Hydra run dir: ``.hydra/config.yaml``, ``metrics.csv``, ``checkpoints/{last,final}.pt``,
``eval_final/`` (the 100-trial protocol at the end), the logger backend's files, ``summary.json``.
``resume=<run dir>`` continues that run (in that directory) to its ``collector.total_frames``.
"""

from __future__ import annotations

import copy
import json
import math
import random
import time
from collections import deque
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.data import Bounded
from tqdm import tqdm

from nav.agents import ALGOS
from nav.checkpoint import (
    FORMAT,
    CheckpointError,
    atomic_save,
    check_compatible,
    load_checkpoint,
    resolve_checkpoint_path,
    rng_state,
    set_rng_state,
)
from nav.envs.sim import AFTER_GOAL
from nav.logging import MetricsCSV, make_logger
from nav.replay import NStepWriter, anneal_beta, make_replay_buffer, validate_replay_cfg


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda when present, else cpu. The learner runs there; collection stays on CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda") and not str(name).startswith("cuda:"):
        raise ValueError(f"device={name!r} is not one of auto, cpu, cuda")
    if str(name).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={name!r} requested but CUDA is not available on this machine")
    return torch.device(name)


def validate_cfg(cfg: DictConfig) -> None:
    """Fail fast, naming the key, on values that would break deep inside a run."""
    if cfg.agent.algo not in ALGOS:
        raise ValueError(f"agent.algo={cfg.agent.algo!r} is not one of {ALGOS}")
    checks = {
        "collector.total_frames": int(cfg.collector.total_frames) > 0,
        "collector.frames_per_batch": int(cfg.collector.frames_per_batch) > 0,
        "collector.init_random_frames": int(cfg.collector.init_random_frames) >= 0,
        "optim.batch_size": int(cfg.optim.batch_size) > 0,
        "optim.utd_ratio": float(cfg.optim.utd_ratio) > 0,
        "eval.every_frames": int(cfg.eval.every_frames) >= 0,
        "eval.trials_per_target": int(cfg.eval.trials_per_target) >= 1,
        "checkpoint.every_frames": int(cfg.checkpoint.every_frames) >= 0,
        "log_every_frames": int(cfg.log_every_frames) > 0,
    }
    for key, ok in checks.items():
        if not ok:
            raise ValueError(f"{key}={OmegaConf.select(cfg, key)} is out of range")
    validate_replay_cfg(cfg.replay)
    if cfg.env.get("after_goal", "start") not in AFTER_GOAL:
        raise ValueError(f"env.after_goal={cfg.env.after_goal!r} is not one of {', '.join(AFTER_GOAL)}")
    if cfg.logger.backend not in ("csv", "tensorboard", "rerun", "none"):
        raise ValueError(f"logger.backend={cfg.logger.backend!r} is not one of csv, tensorboard, rerun, none")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class EpisodeStats:
    """Moving averages over the last ``window`` finished training episodes (paper Fig. 4 uses a moving average)."""

    def __init__(self, window: int = 100):
        self.rewards: deque[float] = deque(maxlen=window)
        self.outcomes: deque[int] = deque(maxlen=window)
        self.count = 0

    def add(self, batch) -> None:
        done = batch["next", "done"].reshape(-1)
        if not done.any():
            return
        self.rewards.extend(batch["next", "episode_reward"].reshape(-1)[done].tolist())
        self.outcomes.extend(batch["next", "outcome"].reshape(-1)[done].tolist())
        self.count += int(done.sum())

    def row(self) -> dict:
        if not self.rewards:
            return {"episodes": self.count}
        out = np.asarray(self.outcomes)
        return {
            "episodes": self.count,
            "episode_reward_ma": float(np.mean(self.rewards)),
            "episode_success_ma": float(np.mean(out == 1)),
            "episode_collision_ma": float(np.mean(out == 2)),
        }

    def state_dict(self) -> dict:
        return {"rewards": list(self.rewards), "outcomes": list(self.outcomes), "count": self.count}

    def load_state_dict(self, s: dict) -> None:
        self.rewards.extend(s["rewards"])
        self.outcomes.extend(s["outcomes"])
        self.count = s["count"]


def _eval_row(result: dict) -> dict:
    s = result["summary"]
    return {
        "eval_frames": result["frames"],
        "eval_success": s["success"],
        "eval_collision": s["collision"],
        "eval_timeout": s["timeout"],
        "eval_return": s.get("mean_return", float("nan")),
    }


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """Run (or resume) one training run; returns the final summary (also written to summary.json)."""
    from nav.agents import make_agent, update
    from nav.collectors import EvalAgent, env_knobs, make_collector
    from nav.scenarios import load_scenario

    validate_cfg(cfg)
    ckpt = None
    if cfg.resume:
        ckpt = load_checkpoint(resolve_checkpoint_path(cfg.resume, prefer=("last.pt",)))
        check_compatible(ckpt, cfg)
        run_dir = Path(ckpt["path"]).parent.parent  # keep writing into the run being resumed
    run_dir.mkdir(parents=True, exist_ok=True)
    device = resolve_device(cfg.device)
    seed = int(cfg.seed)
    seed_everything(seed)
    scenario = load_scenario(cfg.scenario.name)  # clear error for an unknown name / bad MJCF, before any worker starts

    agent = make_agent(cfg, Bounded(-1.0, 1.0, shape=(2,)), device=device)
    rb = make_replay_buffer(cfg.replay, batch_size=int(cfg.optim.batch_size), device=str(device))
    writer = NStepWriter(rb, agent.n_steps, agent.gamma)
    stats = EpisodeStats()
    frames = updates = 0
    last_eval: dict | None = None
    if ckpt is not None:
        agent.loss_module.load_state_dict(ckpt["state"]["loss"])
        for name, opt in agent.optimizers.items():
            opt.load_state_dict(ckpt["state"]["optim"][name])
        if ckpt.get("replay") is not None:
            rb.load_state_dict(ckpt["replay"])
        stats.load_state_dict(ckpt["episodes"])
        frames, updates = int(ckpt["frames"]), int(ckpt["updates"])
        last_eval = ckpt.get("last_eval")
        set_rng_state(ckpt["rng"])

    total = int(cfg.collector.total_frames)
    if frames >= total:
        raise CheckpointError(f"run {run_dir} already reached total_frames={total} (at {frames}); nothing to resume")
    c = cfg.collector
    init_random = max(int(c.init_random_frames) - frames, 0)
    # Collection stays on CPU: with a CUDA learner the workers get a CPU copy, refreshed after each train phase.
    collect_policy = agent.policy_explore if device.type == "cpu" else copy.deepcopy(agent.policy_explore).to("cpu")
    collector = make_collector(
        OmegaConf.merge(cfg, {"collector": {"init_random_frames": init_random}}),
        collect_policy, total_frames=total - frames, seed=seed + frames,
    )
    metrics_csv = MetricsCSV(run_dir / "metrics.csv", resume_frames=frames if ckpt else None)
    logger = make_logger(cfg.logger.backend, run_dir, exp_name=f"{cfg.agent.name}_{cfg.scenario.name}")
    if logger is not None and ckpt is None:
        logger.log_hparams(cfg)
    knobs = env_knobs(cfg)
    eval_results: list[dict] = []
    evaluator = EvalAgent(agent.policy_eval, scenario, cfg.eval.trials_per_target, seed, knobs,
                          background=bool(cfg.eval.background), on_result=eval_results.append,
                          record=getattr(logger, "recording", None))

    def checkpoint(name: str, with_replay: bool) -> None:
        atomic_save(
            {
                "format": FORMAT, "agent": cfg.agent.name, "algo": cfg.agent.algo, "scenario": str(cfg.scenario.name),
                "cfg": OmegaConf.to_container(cfg, resolve=True), "frames": frames, "updates": updates,
                "state": {"loss": agent.loss_module.state_dict(),
                          "optim": {k: o.state_dict() for k, o in agent.optimizers.items()}},
                "rng": rng_state(), "episodes": stats.state_dict(), "last_eval": last_eval,
                "replay": rb.state_dict() if with_replay else None,
            },
            run_dir / "checkpoints" / name,
        )

    every_eval, every_ckpt, every_log = (int(cfg.eval.every_frames), int(cfg.checkpoint.every_frames),
                                         int(cfg.log_every_frames))
    next_eval = _next_multiple(frames, every_eval)
    next_ckpt = _next_multiple(frames, every_ckpt)
    next_log = _next_multiple(frames, every_log)
    utd, batch_size = float(cfg.optim.utd_ratio), int(cfg.optim.batch_size)
    learn_from = max(int(c.init_random_frames), batch_size)
    acc, acc_n = None, 0
    t_collect = t_train = 0.0
    t_start = time.perf_counter()
    frames0, updates0 = frames, updates
    pbar = tqdm(total=total, initial=frames, disable=not cfg.progress, unit="frame", dynamic_ncols=True,
                desc=f"{cfg.agent.name}/{cfg.scenario.name}")
    it = iter(collector)
    try:
        while True:
            t0 = time.perf_counter()
            try:
                batch = next(it)
            except StopIteration:
                break
            except RuntimeError as e:
                if "process failed" in str(e) or "worker" in str(e).lower():
                    checkpoint("last.pt", with_replay=bool(cfg.checkpoint.save_replay))  # nothing is lost
                    raise RuntimeError(
                        f"a collector worker died; the run stops at {frames} frames with checkpoints/last.pt "
                        f"saved (continue with resume={run_dir}): {e}"
                    ) from e
                raise
            t1 = time.perf_counter()
            t_collect += t1 - t0
            n = batch.numel()
            frames += n
            writer.extend(batch)
            stats.add(batch)

            if frames >= learn_from and len(rb) >= batch_size:
                beta = anneal_beta(rb, cfg.replay, frames, total)
                for _ in range(max(int(round(utd * n)), 1)):
                    sample = rb.sample()
                    m = update(agent, sample)
                    if cfg.replay.prioritized:
                        rb.update_tensordict_priority(sample)
                    acc = m if acc is None else acc + m
                    acc_n += 1
                    updates += 1
                if collect_policy is not agent.policy_explore:
                    TensorDict.from_module(collect_policy).data.update_(
                        TensorDict.from_module(agent.policy_explore).data.to("cpu"))
                collector.update_policy_weights_()
            t_train += time.perf_counter() - t1
            pbar.update(n)

            if every_eval and frames >= next_eval:
                evaluator.trigger(agent.policy_eval, frames)
                next_eval = _next_multiple(frames, every_eval)
            if eval_results:
                last_eval = _eval_row(eval_results.pop())
                eval_results.clear()

            if frames >= next_log or frames >= total:
                elapsed = time.perf_counter() - t_start
                row = {"frames": frames, "updates": updates, **stats.row(), **(last_eval or {}),
                       "buffer_size": len(rb), "sps": (frames - frames0) / max(elapsed, 1e-9),
                       "updates_per_s": (updates - updates0) / max(t_train, 1e-9),
                       "time_collect": t_collect, "time_train": t_train, "time_total": elapsed}
                if acc_n:
                    row.update({k: float(v) / acc_n for k, v in acc.items()})
                    if cfg.replay.prioritized:
                        row["beta"] = beta
                        row["priority_mean"] = float(rb.sampler._sum_tree.query(0, len(rb)) / len(rb))
                acc, acc_n = None, 0
                metrics_csv.write(row)
                if logger is not None:
                    logger.log_metrics({k: v for k, v in row.items() if k != "frames" and _finite(v)}, step=frames)
                pbar.set_postfix(sps=f"{row['sps']:.0f}", ups=f"{row['updates_per_s']:.1f}",
                                 R=f"{row.get('episode_reward_ma', float('nan')):.1f}",
                                 eval=f"{(last_eval or {}).get('eval_success', float('nan')):.0f}%")
                next_log = _next_multiple(frames, every_log)

            if every_ckpt and frames >= next_ckpt and frames < total:
                checkpoint("last.pt", with_replay=bool(cfg.checkpoint.save_replay))
                next_ckpt = _next_multiple(frames, every_ckpt)
    finally:
        pbar.close()
        collector.shutdown()
        if evaluator.pending:
            evaluator.wait()

    checkpoint("last.pt", with_replay=bool(cfg.checkpoint.save_replay))
    checkpoint("final.pt", with_replay=False)
    # Final evaluation: the paper protocol (4 targets x final_trials_per_target), synchronously.
    from nav.evaluate import evaluate_policy

    _, final = evaluate_policy(
        agent.policy_eval, scenario, trials_per_target=int(cfg.eval.final_trials_per_target), seed=seed,
        out_dir=run_dir / "eval_final", record=run_dir / "eval_final" / "eval.rrd",
        meta={"agent": cfg.agent.name, "scenario": str(cfg.scenario.name), "seed": seed,
              "checkpoint": str(run_dir / "checkpoints" / "final.pt"), "train_scenario": str(cfg.scenario.name)},
        **knobs,
    )
    elapsed = time.perf_counter() - t_start
    summary = {
        "agent": cfg.agent.name, "scenario": str(cfg.scenario.name), "seed": seed, "frames": frames,
        "updates": updates, "wall_time_s": elapsed, "sps": (frames - frames0) / max(elapsed, 1e-9),
        "updates_per_s": (updates - updates0) / max(t_train, 1e-9), "device": str(device),
        "final_eval": {k: final[k] for k in ("success", "collision", "timeout") if k in final},
        **stats.row(),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    metrics_csv.close()
    if logger is not None and hasattr(logger, "close"):
        logger.close()
    print(f"\n{cfg.agent.name} on {cfg.scenario.name}: {frames} frames, {updates} updates in {elapsed:.0f} s "
          f"({summary['sps']:.0f} frames/s, {summary['updates_per_s']:.1f} updates/s); final evaluation "
          f"success {final['success']:.0f}%, collision {final['collision']:.0f}%, timeout {final['timeout']:.0f}%; "
          f"run dir {run_dir}")
    print(json.dumps(summary))
    return summary


def _next_multiple(x: int, every: int) -> int:
    return (x // every + 1) * every if every else math.inf


def _finite(v) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


@hydra.main(version_base="1.3", config_path="../configs", config_name="train")
def main(cfg: DictConfig) -> float:
    from hydra.core.hydra_config import HydraConfig

    summary = train(cfg, Path(HydraConfig.get().runtime.output_dir))
    return summary["final_eval"].get("success", float("nan"))


if __name__ == "__main__":
    main()
