"""``python -m nav.train agent=pdsrl_p scenario=s3`` — parallel off-policy training (the paper's main job).

The loop (modelled on torchrl's sota-implementations/sac):

    collect (4 workers x batched env) -> N-step -> replay.extend
    -> utd_ratio x frames updates (sample, loss, optimiser steps, SoftUpdate, PER priorities)
    -> weight sync to the workers -> log / evaluate (5th agent, background) / checkpoint

Outputs in the Hydra run dir: ``.hydra/config.yaml``, ``metrics.csv``, ``evals.csv``, ``checkpoints/{last,final}.pt``,
``eval_policies/`` (the weights the periodic evaluations tested: ``best.pt``, ``eval.keep_policies``), ``eval_final/``
(the 100-trial protocol at the end; for SAC and PDSRL also ``eval_final_sample/``, the same protocol with sampled
actions, ``eval.final_sampled``), the logger backend's files, ``summary.json``.
``resume=<run dir>`` continues that run (in that directory) to its ``collector.total_frames``.
"""

from __future__ import annotations

import copy
import json
import math
import random
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tqdm import tqdm

from nav.checkpoint import (
    FORMAT,
    CheckpointError,
    EvalPolicyKeeper,
    atomic_save,
    check_compatible,
    load_checkpoint,
    resolve_checkpoint_path,
    rng_state,
    set_rng_state,
)
from nav.cli import pop_debug_flag, user_errors
from nav.envs.knobs import setup_name
from nav.logging import EVAL_COLUMNS, EpisodeStats, MetricsCSV, eval_row, make_logger
from nav.replay import NStepWriter, load_replay_state, make_replay_buffer, replay_state
from nav.resources import config_dir
from nav.run_control import NonFiniteError, RunInterrupted, RunLock, StopSignal
from nav.validation import STOCHASTIC_ALGOS, check_setup_keys, preflight, resolve_device, validate_cfg

__all__ = ["train", "validate_cfg", "check_setup_keys", "seed_everything", "RunLock", "StopSignal", "EpisodeStats",
           "RunInterrupted", "NonFiniteError", "final_evaluations", "main"]


def quiet_library_logs() -> None:
    """Keep torchrl's INFO lines ("Initialized LazyTensorStorage ...") and torch's CUDA_HOME warning of its C++
    extension builder (inductor kernels on a CPU-only machine) out of the progress bar; warnings still show."""
    import logging

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    logging.getLogger("torch.utils.cpp_extension").setLevel(logging.ERROR)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """Run (or resume) one training run; returns the final summary (also written to summary.json).

    User errors (a bad setting, scenario or checkpoint) are raised as ValueError / CheckpointError before any
    worker starts. SIGINT/SIGTERM write ``last.pt`` and raise RunInterrupted; a diverged loss raises
    NonFiniteError naming the loss, the frame and the last good checkpoint.
    """
    from nav.envs.knobs import env_knobs
    from nav.scenarios import load_scenario

    validate_cfg(cfg)
    ckpt = None
    if cfg.resume:
        ckpt = load_checkpoint(resolve_checkpoint_path(cfg.resume, prefer=("last.pt",)))
        check_compatible(ckpt, cfg)
        run_dir = Path(ckpt["path"]).parent.parent  # keep writing into the run being resumed
    device = resolve_device(cfg.device)
    seed = int(cfg.seed)
    scenario = load_scenario(cfg.scenario.name)  # clear error for an unknown name / bad MJCF, before any worker starts
    knobs = env_knobs(cfg)  # the env every part of the run builds: derived once, here
    preflight(cfg, scenario, knobs)
    total = int(cfg.collector.total_frames)
    if ckpt is not None and int(ckpt["frames"]) >= total and (run_dir / "summary.json").exists():
        raise CheckpointError(f"run {run_dir} already reached total_frames={total} (at {ckpt['frames']}) and has "
                              f"its summary.json; nothing to resume")
    lock = RunLock(run_dir)
    try:
        return _train(cfg, run_dir, ckpt, device, seed, scenario, total, knobs)
    finally:
        lock.release()


def _train(cfg: DictConfig, run_dir: Path, ckpt, device, seed: int, scenario, total: int, knobs: dict) -> dict:
    """The run (``train`` validated it and holds its lock): setup, the loop of torchrl's sota SAC (collect, replay,
    learn, sync weights, log / evaluate / checkpoint), the final evaluations and ``summary.json``."""
    from nav.collectors import WorkerError, iterate, make_collector, update_policy_weights
    from nav.collectors import shutdown as shutdown_collector
    from nav.learner import Learner

    quiet_library_logs()
    seed_everything(seed)
    agent, rb, stats, frames, updates, last_eval = _setup_agent(cfg, ckpt, device, knobs)
    writer = NStepWriter(rb, agent.n_steps, agent.gamma)
    metrics_csv = MetricsCSV(run_dir / "metrics.csv", resume_frames=frames if ckpt else None)
    evals_csv = MetricsCSV(run_dir / "evals.csv", resume_frames=frames if ckpt else None, columns=EVAL_COLUMNS,
                           key="eval_frames")
    logger = make_logger(cfg.logger.backend, run_dir, exp_name=f"{cfg.agent.name}_{cfg.scenario.name}")
    if logger is not None and ckpt is None:
        logger.log_hparams(cfg)
    evals = Evaluations(cfg, run_dir, agent, scenario, seed, knobs, evals_csv, logger)
    last_path = run_dir / "checkpoints" / "last.pt"
    learner = Learner(agent, rb, cfg, metrics_csv, last_path, updates)

    def checkpoint(name: str, with_replay: bool = bool(cfg.checkpoint.save_replay)) -> None:
        save_run(run_dir / "checkpoints" / name, cfg, agent, rb, stats, frames, learner.updates, last_eval,
                 with_replay)

    every_eval, every_ckpt, every_log = (int(cfg.eval.every_frames), int(cfg.checkpoint.every_frames),
                                         int(cfg.log_every_frames))
    next_eval, next_ckpt, next_log = (_next_multiple(frames, e) for e in (every_eval, every_ckpt, every_log))
    clock = {"collect": 0.0, "train": 0.0, "start": time.perf_counter(), "frames0": frames, "updates0": updates}
    stop = StopSignal()
    if frames < total:
        # Collection stays on CPU: with a CUDA learner the workers get a CPU copy, refreshed after each train phase
        collect_policy = (agent.policy_explore if device.type == "cpu"
                          else copy.deepcopy(agent.policy_explore).to("cpu"))
        init_random = max(int(cfg.collector.init_random_frames) - frames, 0)
        collector = make_collector(OmegaConf.merge(cfg, {"collector": {"init_random_frames": init_random}}),
                                   collect_policy, total_frames=total - frames, seed=seed + frames, knobs=knobs)
        if cfg.progress:
            tqdm.write(f"[nav.train] {cfg.agent.name} on {cfg.scenario.name} (setup={setup_name(cfg)}), seed {seed}: "
                       f"{total} frames into {run_dir}")
        pbar = tqdm(total=total, initial=frames, disable=not cfg.progress, unit="frame", dynamic_ncols=True,
                    desc=f"{cfg.agent.name}/{cfg.scenario.name}")
        it = iterate(collector)  # a dead worker raises WorkerError within ~1 s (nav.collectors.guard)

        def worker_died(e: Exception) -> RuntimeError:
            checkpoint("last.pt")  # nothing is lost
            return RuntimeError(f"a collector worker died; the run stops at {frames} frames with "
                                f"checkpoints/last.pt saved (continue with resume={run_dir}): {e}")

        with stop:
            try:
                while stop.received is None:
                    t0 = time.perf_counter()
                    try:  # collect
                        batch = next(it)
                    except StopIteration:
                        break
                    except WorkerError as e:
                        if stop.received is not None:
                            break  # a scheduler may signal the workers too: the batch in flight is abandoned
                        raise worker_died(e) from e
                    t1 = time.perf_counter()
                    clock["collect"] += t1 - t0
                    frames += batch.numel()
                    writer.extend(batch)
                    stats.add(batch)
                    if learner.ready(frames):  # learn, then hand the new weights to the workers
                        learner.phase(batch.numel(), frames, total, stop)
                        if collect_policy is not agent.policy_explore:
                            TensorDict.from_module(collect_policy).data.update_(
                                TensorDict.from_module(agent.policy_explore).data.to("cpu"))
                        try:
                            update_policy_weights(collector)  # polls the workers while it waits for them
                        except WorkerError as e:  # a worker died while the learner trained
                            if stop.received is not None:
                                break
                            raise worker_died(e) from e
                    clock["train"] += time.perf_counter() - t1
                    pbar.update(batch.numel())

                    if every_eval and frames >= next_eval:  # evaluate (background), log, checkpoint
                        evals.trigger(frames)
                        next_eval = _next_multiple(frames, every_eval)
                    if frames >= total and evals.evaluator.pending:
                        evals.evaluator.wait()  # the last periodic evaluation goes into the last row
                    last_eval = evals.drain(frames) or last_eval
                    if frames >= next_log or frames >= total:
                        emit(log_row(frames, learner, stats, last_eval, rb, evals, clock), metrics_csv, logger, pbar)
                        next_log = _next_multiple(frames, every_log)
                    if every_ckpt and frames >= next_ckpt and frames < total:
                        checkpoint("last.pt")
                        next_ckpt = _next_multiple(frames, every_ckpt)
            finally:
                pbar.close()
                shutdown_collector(collector, timeout_s=5.0)  # bounded: kills what does not stop
                if stop.received is not None or sys.exc_info()[0] is not None:
                    evals.evaluator.cancel_queued()  # stopping or failing: no new evaluation, the checkpoint first
                else:
                    evals.evaluator.wait()
            checkpoint("last.pt")
            if stop.received is not None:
                evals.evaluator.wait(timeout=10.0, raise_errors=False)
                evals.drain(frames)
                metrics_csv.close()
                evals_csv.close()
                raise RunInterrupted(stop.name, 128 + stop.received, frames, run_dir)
        checkpoint("final.pt", with_replay=False)
    elif not (run_dir / "checkpoints" / "final.pt").exists():  # resumed after its last batch, before final.pt
        checkpoint("final.pt", with_replay=False)

    # Final evaluation: the paper protocol (4 targets x final_trials_per_target), synchronously. A run resumed
    # after its last checkpoint (interrupted during this evaluation) comes straight here.
    finals = final_evaluations(cfg, run_dir, scenario, seed, knobs, evals.policy, evals.actor)
    summary = write_summary(run_dir, cfg, agent, device, frames, learner, stats, finals, clock)
    evals.drain(frames)
    metrics_csv.close()
    evals_csv.close()
    if logger is not None and hasattr(logger, "close"):
        logger.close()
    return summary


def _setup_agent(cfg: DictConfig, ckpt, device, knobs: dict):
    """The agent, its replay and the episode statistics, restored from ``ckpt`` when resuming:
    (agent, rb, stats, frames, updates, last_eval)."""
    from nav.agents import env_action_spec, load_optimizer_state, make_agent

    agent = make_agent(cfg, env_action_spec(cfg, knobs), device=device)
    rb = make_replay_buffer(cfg.replay, batch_size=int(cfg.optim.batch_size), device=str(device))
    stats = EpisodeStats()
    if ckpt is None:
        return agent, rb, stats, 0, 0, None
    try:
        agent.loss_module.load_state_dict(ckpt["state"]["loss"])
        load_optimizer_state(agent, ckpt["state"]["optim"])
    except (RuntimeError, KeyError, ValueError) as e:
        raise CheckpointError(f"checkpoint {ckpt['path']} does not fit agent {cfg.agent.name} as configured "
                              f"now: {e}") from e
    if ckpt.get("replay") is not None:
        load_replay_state(rb, ckpt["replay"], int(cfg.replay.size))
    stats.load_state_dict(ckpt["episodes"])
    set_rng_state(ckpt["rng"])
    return agent, rb, stats, int(ckpt["frames"]), int(ckpt["updates"]), ckpt.get("last_eval")


def save_run(path: Path, cfg: DictConfig, agent, rb, stats: EpisodeStats, frames: int, updates: int, last_eval,
             with_replay: bool) -> None:
    """A run checkpoint (``last.pt`` / ``final.pt``), written atomically: everything a resume needs."""
    atomic_save({
        "format": FORMAT, "agent": cfg.agent.name, "algo": cfg.agent.algo, "scenario": str(cfg.scenario.name),
        "cfg": OmegaConf.to_container(cfg, resolve=True), "frames": frames, "updates": updates,
        "state": {"loss": agent.loss_module.state_dict(),
                  "optim": {k: o.state_dict() for k, o in agent.optimizers.items()}},
        "rng": rng_state(), "episodes": stats.state_dict(), "last_eval": last_eval,
        "replay": replay_state(rb) if with_replay else None,
    }, path)


class Evaluations:
    """The periodic evaluations of a run: the fifth agent (``nav.collectors.EvalAgent``, background) on the
    ``eval.actor``'s weights, the policies it tested (``eval_policies/``), and their evals.csv rows."""

    def __init__(self, cfg: DictConfig, run_dir: Path, agent, scenario, seed: int, knobs: dict, evals_csv, logger):
        from nav.agents import target_eval_policy
        from nav.collectors import EvalAgent

        self.agent, self.evals_csv, self.results = agent, evals_csv, []
        self.keeper = EvalPolicyKeeper(run_dir, str(cfg.eval.get("keep_policies", "best")), {
            "agent": cfg.agent.name, "algo": cfg.agent.algo, "scenario": str(cfg.scenario.name),
            "cfg": OmegaConf.to_container(cfg, resolve=True)})
        self.actor = str(cfg.eval.get("actor", "online"))
        both = self.actor == "target" or cfg.eval.get("final_both_actors")
        self.target_policy = target_eval_policy(agent) if both else None
        self.evaluator = EvalAgent(self.policy(), scenario, cfg.eval.trials_per_target, seed, knobs,
                                   background=bool(cfg.eval.background), on_result=self._on_result,
                                   record=getattr(logger, "recording", None))

    def policy(self, actor: str | None = None):
        """The evaluation policy of ``actor`` (default ``eval.actor``): the online one, or the target actor's
        current weights."""
        from nav.agents import refresh_target_policy

        if (actor or self.actor) == "online":
            return self.agent.policy_eval
        return refresh_target_policy(self.agent, self.target_policy)

    def _on_result(self, result: dict) -> None:  # in the evaluation thread: keep the tested weights, hand it over
        self.keeper(result)
        result.pop("policy_state", None)
        self.results.append(result)

    def trigger(self, frames: int) -> None:
        self.evaluator.trigger(self.policy(), frames)  # queued if one is running (counted if dropped)

    def drain(self, frames: int) -> dict | None:
        """Each finished evaluation gets its evals.csv row; returns the latest one's row (metrics.csv repeats it)."""
        row = None
        while self.results:
            row = eval_row(self.results.pop(0))
            self.evals_csv.write({**row, "frames": frames})
        return row


def log_row(frames: int, learner, stats: EpisodeStats, last_eval, rb, evals: Evaluations, clock: dict) -> dict:
    """One metrics.csv row: progress, episode statistics, the last evaluation, speed and the learner's means."""
    elapsed = time.perf_counter() - clock["start"]
    row = {"frames": frames, "updates": learner.updates, **stats.row(), **(last_eval or {}),
           "buffer_size": len(rb), "sps": (frames - clock["frames0"]) / max(elapsed, 1e-9),
           "updates_per_s": (learner.updates - clock["updates0"]) / max(clock["train"], 1e-9),
           "time_collect": clock["collect"], "time_train": clock["train"], "time_total": elapsed,
           "eval_skipped": evals.evaluator.skipped, "nonfinite_updates": learner.nonfinite,
           "learner_threads": torch.get_num_threads()}
    row.update(learner.log_row(frames))
    return row


def emit(row: dict, metrics_csv, logger, pbar) -> None:
    """A log row to metrics.csv, the logger backend and the progress bar."""
    metrics_csv.write(row)
    if logger is not None:
        logger.log_metrics({k: v for k, v in row.items() if k != "frames" and _finite(v)}, step=row["frames"])
    pbar.set_postfix(sps=f"{row['sps']:.0f}", ups=f"{row['updates_per_s']:.1f}",
                     R=f"{row.get('episode_reward_ma', float('nan')):.1f}",
                     eval=f"{row.get('eval_success', float('nan')):.0f}%")


def write_summary(run_dir: Path, cfg: DictConfig, agent, device, frames: int, learner, stats: EpisodeStats,
                  finals: dict, clock: dict) -> dict:
    """summary.json (and its last stdout line) from the final evaluations and the run's totals."""
    elapsed = time.perf_counter() - clock["start"]
    final, final_sample = finals["final_eval"], finals.get("final_eval_sample")
    summary = {
        "agent": cfg.agent.name, "scenario": str(cfg.scenario.name), "seed": int(cfg.seed), "frames": frames,
        "updates": learner.updates, "wall_time_s": elapsed, "sps": (frames - clock["frames0"]) / max(elapsed, 1e-9),
        "updates_per_s": (learner.updates - clock["updates0"]) / max(clock["train"], 1e-9), "device": str(device),
        "precision": agent.precision, "compile": agent.compile or "false", "fused": agent.fused,  # as resolved (auto)
        "cudagraphs": agent.cudagraphs, "critic_dead_at": learner.critic_dead_at,
        **{name: {k: r[k] for k in ("success", "collision", "timeout") if k in r} for name, r in finals.items()},
        "eval_actor": str(cfg.eval.get("actor", "online")),
        **stats.row(),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"\n{cfg.agent.name} on {cfg.scenario.name}: {frames} frames, {learner.updates} updates in {elapsed:.0f} s "
          f"({summary['sps']:.0f} frames/s, {summary['updates_per_s']:.1f} updates/s); final evaluation "
          f"success {final['success']:.0f}%, collision {final['collision']:.0f}%, timeout {final['timeout']:.0f}%"
          + (f" (sampled actions: {final_sample['success']:.0f}% success)" if final_sample is not None else "")
          + f"; run dir {run_dir}")
    print(json.dumps(summary))
    return summary


def final_evaluations(cfg: DictConfig, run_dir: Path, scenario, seed: int, knobs: dict, eval_policy,
                      eval_actor: str) -> dict[str, dict]:
    """The final evaluations of a run, by summary.json key: ``final_eval`` (``eval.actor``'s deterministic policy,
    the Table I number, in eval_final/); ``final_eval_sample`` (SAC family, ``eval.final_sampled``: the same
    actor's sampled actions, in eval_final_sample/); ``final_eval_<other actor>`` (``eval.final_both_actors``);
    ``final_eval_best`` (``eval.final_best``: the periodic evaluations' best snapshot, eval_policies/best.pt)."""
    from nav.evaluation.protocol import evaluate_policy
    from nav.models import sampled_policy

    trials = int(cfg.eval.final_trials_per_target)
    meta = {"agent": cfg.agent.name, "scenario": str(cfg.scenario.name), "seed": seed,
            "checkpoint": str(run_dir / "checkpoints" / "final.pt"), "train_scenario": str(cfg.scenario.name),
            "setup": setup_name(cfg)}

    def run(policy, out: str, record: bool = False, **extra) -> dict:
        t0 = time.perf_counter()
        if cfg.progress:
            tqdm.write(f"[nav.train] final evaluation {out}/: {4 * trials} trials ({extra})")
        result = evaluate_policy(policy, scenario, trials_per_target=trials, seed=seed, out_dir=run_dir / out,
                                 record=run_dir / out / "eval.rrd" if record else None, meta={**meta, **extra},
                                 **knobs)[1]
        if cfg.progress:
            tqdm.write(f"[nav.train]   success {result['success']:.0f}%, collision {result['collision']:.0f}%, "
                       f"timeout {result['timeout']:.0f}% in {time.perf_counter() - t0:.0f} s")
        return result

    out = {"final_eval": run(eval_policy(), "eval_final", record=True, actor=eval_actor)}
    if cfg.eval.get("final_sampled", True) and cfg.agent.algo in STOCHASTIC_ALGOS:
        # the same protocol with the stochastic policy's own samples (nav.models.TanhSample): the deterministic
        # tanh(loc) can park the robot where its samples reach the goal (experiments/FINDINGS.md), and Table I
        # reports only the deterministic one, as the paper does. The report's sampled.md sets them side by side.
        out["final_eval_sample"] = run(sampled_policy(eval_policy()), "eval_final_sample", action="sample",
                                       actor=eval_actor)
    if cfg.eval.get("final_both_actors", False):
        other = "online" if eval_actor == "target" else "target"
        out[f"final_eval_{other}"] = run(eval_policy(other), f"eval_final_{other}", actor=other)
    best = run_dir / "eval_policies" / "best.pt"
    if cfg.eval.get("final_best", False) and best.is_file():
        # the paper's way: one hand-picked snapshot, here the one the periodic evaluations scored best
        # (nav.checkpoint.EvalPolicyKeeper), through the same 100-trial protocol
        from nav.checkpoint import load_policy

        frames = int(load_checkpoint(best).get("frames", -1))
        out["final_eval_best"] = run(load_policy(best)[0], "eval_final_best", actor=eval_actor, snapshot_frames=frames)
    return out


def _next_multiple(x: int, every: int) -> int:
    return (x // every + 1) * every if every else math.inf


def _finite(v) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
def main(cfg: DictConfig) -> float:
    """Hydra entry point. Exit codes: 0 done, 2 a user error (one line, no traceback; ``--debug`` shows it),
    128 + signal when SIGINT/SIGTERM stopped the run (resumable), 1 anything else (with its traceback)."""
    from hydra.core.hydra_config import HydraConfig

    from nav.validation import check_replay_owner

    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    explicit = [o.split("=", 1)[1] for o in hc.overrides.task if o.startswith("replay=")]
    # Hydra made the run dir for this job (its .hydra/ and train.log): a run refused at validation removes it. Not
    # a dir that existed before (``hydra.run.dir=`` given, e.g. by nav.paper, which logs into it)
    fresh = not cfg.resume and run_dir.resolve() not in _PREEXISTING  # removed only while still untouched
    with user_errors("nav.train", cleanup=run_dir if fresh else None):
        try:
            if explicit:
                check_replay_owner(cfg, explicit[-1])
            summary = train(cfg, run_dir)
        except RunInterrupted as e:
            print(f"nav.train: {e}", file=sys.stderr)
            StopSignal.exit_stopped(e.exit_code)
        except NonFiniteError as e:
            print(f"nav.train: error: {e}", file=sys.stderr)
            sys.exit(1)
    return summary["final_eval"].get("success", float("nan"))


#: run dirs named on the command line that existed before Hydra started (never removed on a refused run)
_PREEXISTING: set[Path] = set()

if __name__ == "__main__":
    from nav.cli import check_hydra_overrides

    pop_debug_flag()
    check_hydra_overrides("nav.train", "train")
    _PREEXISTING.update(Path(a.split("=", 1)[1]).resolve() for a in sys.argv[1:]
                        if a.startswith("hydra.run.dir=") and Path(a.split("=", 1)[1]).is_dir())
    main()
