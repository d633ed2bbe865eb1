"""Checkpoints: checksummed atomic writes, resume, and the checks that refuse a checkpoint that does not fit.

A checkpoint file is ``MAGIC`` (8 bytes), the SHA-256 of the payload (32 bytes), then the payload: one
``torch.save`` dict::

    {"format": 1, "agent": "pdsrl_p", "algo": "pdsrl", "scenario": "s1", "cfg": {...resolved config...},
     "frames": 12000, "updates": 11000, "state": {"loss": ..., "optim": {...}},
     "rng": {...}, "episodes": {...}, "last_eval": {...} | None, "replay": {...} | None}

A run directory holds ``.hydra/config.yaml``, ``metrics.csv``, ``checkpoints/{last,final}.pt`` and
``eval_policies/`` (the policy weights of the periodic evaluations, :class:`EvalPolicyKeeper`). Such a policy
snapshot has the same header and ``"kind": "policy"``, ``"state": {"policy": ...}`` and the ``"eval"`` summary of
the evaluation that tested it; it evaluates and exports like ``final.pt`` but cannot be resumed from.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
import random
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or made for another agent/scenario."""


#: file header of a nav checkpoint: magic, then the SHA-256 of the torch.save payload that follows. torch.load
#: alone accepts a file with 4 KiB overwritten inside a tensor (it does not checksum tensor data), so the digest
#: is what tells a damaged checkpoint from a good one. One file, so the write stays atomic (no sidecar to race).
MAGIC = b"NAVCKPT\x02"
_DIGEST = 32


def atomic_save(obj, path: str | Path) -> Path:
    """``torch.save`` (behind the checksum header) to a temporary file in the same directory, fsync, then
    ``os.replace``.

    A crash mid-write leaves the previous checkpoint intact: ``os.replace`` is atomic on POSIX.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    buf = io.BytesIO()
    torch.save(obj, buf)
    payload = buf.getbuffer()
    try:
        with open(tmp, "wb") as f:
            f.write(MAGIC)
            f.write(hashlib.sha256(payload).digest())
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _read_verified(p: Path) -> io.BytesIO:
    """The torch.save payload of ``p`` after checking the header and the digest (CheckpointError otherwise)."""
    data = p.read_bytes()
    head = len(MAGIC) + _DIGEST
    if len(data) < head or data[: len(MAGIC)] != MAGIC:
        raise CheckpointError(f"checkpoint {p} is corrupt or not a nav checkpoint: no nav checkpoint header "
                              f"(plain torch.save files and truncated files are refused)")
    payload = memoryview(data)[head:]
    if hashlib.sha256(payload).digest() != data[len(MAGIC):head]:
        raise CheckpointError(f"checkpoint {p} is corrupt: its SHA-256 checksum does not match its contents "
                              f"(damaged on disk or in transfer); use another checkpoint")
    return io.BytesIO(payload)


def resolve_checkpoint_path(path: str | Path, prefer: tuple[str, ...] = ("final.pt", "last.pt")) -> Path:
    """A ``.pt`` file, or a run dir: the first of ``checkpoints/<prefer...>`` that exists.

    Evaluation prefers ``final.pt``; resuming asks for ``prefer=("last.pt",)``.
    """
    p = Path(path).expanduser()
    if p.is_dir():
        for name in prefer:
            if (p / "checkpoints" / name).is_file():
                return p / "checkpoints" / name
        raise CheckpointError(f"no {' or '.join('checkpoints/' + n for n in prefer)} in run dir {p}")
    if not p.is_file():
        raise CheckpointError(f"checkpoint {p} does not exist")
    return p


#: the run-dir subdirectories that hold checkpoints (training) and policy snapshots (EvalPolicyKeeper)
CHECKPOINT_DIRS = ("checkpoints", "eval_policies")


def run_dir_of(path: str | Path) -> Path:
    """The run directory of a checkpoint file (``<run>/checkpoints/final.pt``, ``<run>/eval_policies/best.pt``),
    or the file's own directory for a ``.pt`` elsewhere."""
    p = Path(path)
    return p.parent.parent if p.parent.name in CHECKPOINT_DIRS else p.parent


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Load and sanity-check a checkpoint (clear error for a missing, corrupt or foreign file)."""
    p = resolve_checkpoint_path(path)
    buf = _read_verified(p)
    try:
        ckpt = torch.load(buf, map_location=map_location, weights_only=False)
    except Exception as e:  # torch raises many types for a truncated / non-torch file
        raise CheckpointError(f"checkpoint {p} is corrupt or not a nav checkpoint: {type(e).__name__}: {e}") from e
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT or "state" not in ckpt:
        raise CheckpointError(f"checkpoint {p} is not a nav checkpoint (format {FORMAT})")
    ckpt["path"] = str(p)
    if isinstance(ckpt["state"], dict) and isinstance(ckpt["state"].get("loss"), dict):
        legacy_sentinel(ckpt["state"]["loss"])  # for evaluation and resume alike
    return ckpt


#: agent keys that fix the shapes of the saved networks: resuming with another value cannot load the weights
ARCH_KEYS = ("obs_dim", "hidden", "num_atoms", "num_quantiles", "head", "n_cos", "variant", "num_qvalue_nets")


def check_compatible(ckpt: dict, cfg: DictConfig) -> None:
    """Refuse to resume a run with another agent, scenario, setup, network shape or a smaller replay than the
    checkpoint's, naming the key and both values."""
    if ckpt.get("kind") == "policy":
        raise CheckpointError(f"checkpoint {ckpt.get('path')} is an evaluation snapshot (the policy weights only: no "
                              f"critic, optimiser or replay), so a run cannot resume from it; resume from the run "
                              f"dir, whose checkpoints/last.pt has them")
    want = {"agent": cfg.agent.name, "algo": cfg.agent.algo, "scenario": str(cfg.scenario.name)}
    for key, value in want.items():
        if ckpt.get(key) != value:
            raise CheckpointError(
                f"checkpoint {ckpt.get('path')} was written for {key}={ckpt.get(key)!r}, "
                f"but this run has {key}={value!r}; resume with the same agent and scenario"
            )
    saved = ckpt.get("cfg") or {}
    if saved:  # a setup sets many keys at once: name it, not the first key it changed
        from nav.envs.knobs import setup_name

        then, now = setup_name(saved), setup_name(cfg)
        if then != now:
            raise CheckpointError(
                f"checkpoint {ckpt.get('path')} was trained with setup={then}, but this run has setup={now} (the "
                f"training default is setup=authors_fixed); resume with setup={then}")
    saved_agent = saved.get("agent") or {}
    now_agent = OmegaConf.to_container(cfg.agent, resolve=True)
    for key in ARCH_KEYS:
        if key in saved_agent and saved_agent[key] != now_agent.get(key):
            raise CheckpointError(
                f"checkpoint {ckpt.get('path')} was written with agent.{key}={saved_agent[key]!r}, but this run "
                f"has agent.{key}={now_agent.get(key)!r}; the saved networks cannot load into these"
            )
    if saved.get("env") and cfg.get("env"):  # the task the policy learnt: a resume must not change what actions mean
        from nav.envs.knobs import env_knobs

        then, now = env_knobs(saved), env_knobs(OmegaConf.to_container(cfg, resolve=True))
        for key in then:
            if then[key] != now[key]:
                raise CheckpointError(
                    f"checkpoint {ckpt.get('path')} was trained with env knob {key}={then[key]!r}, but this run has "
                    f"{key}={now[key]!r}; resume with the run's own settings (e.g. the same setup=)")
    saved_size = (saved.get("replay") or {}).get("size")
    if saved_size is not None and ckpt.get("replay") is not None and int(cfg.replay.size) < int(saved_size):
        raise CheckpointError(
            f"replay.size={cfg.replay.size} is smaller than the checkpoint's replay.size={saved_size} "
            f"({ckpt.get('path')}); resuming would silently drop transitions. Resume with replay.size={saved_size}"
        )


def legacy_sentinel(loss_state: dict) -> None:
    """Checkpoints written before DSAC-T's "not initialised" sentinel became -1 (``nav.losses.dsac``) hold an
    all-NaN ``mean_std``; the quantile variant never sets it. Read that as the sentinel it was, in place, so those
    policies load (``nonfinite_tensors`` would refuse them) and a resumed DSAC-T run initialises it; a partly-NaN
    ``mean_std`` stays refused. Applied by ``load_checkpoint``."""
    ms = loss_state.get("mean_std")
    if isinstance(ms, torch.Tensor) and ms.is_floating_point() and bool(torch.isnan(ms).all()):
        loss_state["mean_std"] = torch.full_like(ms, -1.0)


def nonfinite_tensors(state, prefix: str = "") -> list[str]:
    """Names of the floating-point tensors in a (nested) state dict that hold NaN or inf."""
    bad = []
    if isinstance(state, dict):
        for k, v in state.items():
            bad += nonfinite_tensors(v, f"{prefix}{k}.")
    elif isinstance(state, torch.Tensor) and state.is_floating_point() and not bool(torch.isfinite(state).all()):
        bad.append(prefix.rstrip("."))
    elif isinstance(state, float) and not math.isfinite(state):
        bad.append(prefix.rstrip("."))
    return bad


def rng_state() -> dict:
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    if state.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def load_policy(path: str | Path, device: str = "cpu", actor: str = "auto"):
    """The deterministic evaluation policy of a checkpoint (or run dir) and its config.

    Returns ``(policy_eval, cfg)``; the policy reads ``"observation"`` and writes ``"action"``. ``actor``: ``online``,
    ``target`` (the loss's Polyak-averaged target actor; a full checkpoint whose agent keeps one) or ``auto``, the
    run's own ``eval.actor`` (what its evaluations ran; an evaluation snapshot holds that policy already).
    """
    # local: keeps checkpoint I/O importable without the agent stack
    from nav.agents import env_action_spec, make_agent, target_eval_policy

    ckpt = load_checkpoint(path)  # (old NaN sentinels already read as -1: legacy_sentinel)
    policy_only = ckpt.get("kind") == "policy"  # an EvalPolicyKeeper snapshot
    state = ckpt["state"]["policy" if policy_only else "loss"]
    bad = nonfinite_tensors(state)
    if bad:
        raise CheckpointError(
            f"checkpoint {ckpt['path']} holds non-finite weights ({len(bad)} tensors with NaN/inf, e.g. "
            f"{', '.join(bad[:3])}): the run that wrote it diverged, so there is no policy to evaluate"
        )
    cfg = OmegaConf.create(ckpt["cfg"])
    agent = make_agent(cfg, env_action_spec(cfg), device=device)  # the env's action contract
    try:
        (agent.policy_eval if policy_only else agent.loss_module).load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(f"checkpoint {ckpt['path']} does not match agent {cfg.agent.name}: {e}") from e
    if actor == "auto":
        actor = "online" if policy_only else str(OmegaConf.select(cfg, "eval.actor", default="online") or "online")
    if actor == "target":
        if policy_only:
            raise CheckpointError(f"checkpoint {ckpt['path']} is an evaluation snapshot (one policy's weights): it "
                                  f"has no target actor; load a run's checkpoints/final.pt or last.pt")
        return target_eval_policy(agent), cfg
    if actor != "online":
        raise ValueError(f"actor={actor!r} is not one of online, target")
    agent.policy_eval.eval()
    return agent.policy_eval, cfg


#: ``eval.keep_policies``: which periodic evaluations' policies a run keeps (see EvalPolicyKeeper)
KEEP_POLICIES = ("none", "best", "all")


def check_keep_policies(keep) -> str:
    """``keep`` if it is one of KEEP_POLICIES, else a ValueError naming it (train's validate_cfg calls this before
    a run starts; EvalPolicyKeeper again, for callers of its own)."""
    if keep not in KEEP_POLICIES:
        raise ValueError(f"eval.keep_policies={keep!r} is not one of {KEEP_POLICIES}")
    return keep


class EvalPolicyKeeper:
    """Keeps the weights of the policy that each periodic evaluation tested, in ``<run>/eval_policies/``:
    ``best.pt``, the one with the highest success so far (a tie goes to the later one), and with ``keep="all"``
    also ``frames_<N>.pt`` for every evaluation. Called with each EvalAgent result (in its thread).

    Why: the periodic evaluation (20 trials) and the final one (100 trials of ``final.pt``) can disagree widely.
    PDSRL S2 seed 1 read 100 % from 176 000 to 195 200 frames and got 32 % at 200 000, and without the weights
    the gap could not be replayed (experiments/FINDINGS.md). A snapshot is the policy only (about 0.5 MB for the
    paper's actor; ``keep="all"`` at the default 5 000-frame period is 40 of them per 200 000-frame run):
    ``python -m nav.evaluate checkpoint=<run>/eval_policies/best.pt`` evaluates it like ``final.pt``.
    ``best.pt`` is not what Table I reports: the best of 40 noisy 20-trial evaluations overstates the success
    of the policy it picks, so the tables stay on the final policy, as in the paper.

    A resumed run reads the best success from the ``best.pt`` already there, so a resume never replaces a
    better snapshot with a worse one. ``eval_policies/`` is a small run file, so ``nav.sweep.stash`` carries it.
    """

    def __init__(self, run_dir: str | Path, keep: str, header: dict):
        self.dir = Path(run_dir) / "eval_policies"
        self.keep, self.header = check_keep_policies(keep), dict(header)
        self.best = -math.inf
        if keep != "none" and (self.dir / "best.pt").is_file():
            try:
                self.best = float(load_checkpoint(self.dir / "best.pt")["eval"]["success"])
            except (CheckpointError, KeyError, TypeError, ValueError):
                pass  # an unreadable best.pt is replaced by the next evaluation's

    def __call__(self, result: dict) -> None:
        if self.keep == "none" or result.get("policy_state") is None:
            return
        success = float(result["summary"]["success"])
        snap = {**self.header, "format": FORMAT, "kind": "policy", "frames": int(result["frames"]),
                "state": {"policy": result["policy_state"]},
                "eval": {k: result["summary"][k] for k in ("success", "collision", "timeout", "trials", "mean_return", "per_target")
                         if k in result["summary"]}}
        if self.keep == "all":
            atomic_save(snap, self.dir / f"frames_{int(result['frames']):09d}.pt")
        if success >= self.best:
            atomic_save(snap, self.dir / "best.pt")
            self.best = success
