"""One of nav's four learners on a Gymnasium task with a Box action space: a check against published numbers.

Usage: python -m experiments.gym_baseline --task Pendulum-v1 --agent sac --seed 0 --frames 20000 [--prioritized]
                                          [--eval-episodes 10] [--eval-every 5000] [--device cpu] [--threads 1]
                                          [--v-range LO HI] [--no-progress] [override ...]

``--agent`` is ddpg | sac | pddrl | pdsrl (or a ``_p`` name, the same as ``--prioritized``); each ``override`` is
an OmegaConf dotted key (``agent.tau=0.005``, ``optim.lr=1e-3``, ``optim.compile=false``). Everything else is the
project's defaults (configs/agent/<agent>.yaml, configs/optim/default.yaml, configs/replay/uniform.yaml), built with
the project's own pieces, as ``nav.train`` does: ``nav.agents.make_agent`` (the actors map tanh onto the task's
action box, ``nav.models.action_box``; target entropy -dim(action)), ``nav.replay.make_replay_buffer`` (uniform, or
prioritized with ``--prioritized``: beta annealed by ``anneal_beta``, priorities written back after each update),
``nav.replay.NStepWriter`` (the agent's n_steps) and ``nav.agents.update``.

Loop (SB3's off-policy defaults: one update per environment step): ``collector.init_random_frames`` (1000) uniform
random actions in the box, then the exploration policy (OU noise for the DDPG family, the tanh-Gaussian's samples for
the SAC family); from max(init_random_frames, batch_size) frames on, ``optim.utd_ratio`` (1) updates per frame.
A time-limit truncation bootstraps, a termination does not (Gymnasium's two flags, kept apart).

PDDRL's categorical support follows Acme's rule (``nav.losses.d4pg.categorical_support``: v_max = r_max / (1 -
gamma), v_min = r_min / (1 - gamma)) from the reward range of a task in ``TASKS``; for another task give
``--v-range`` (or ``agent.v_min=... agent.v_max=...``), else the arena's [-20, 200] stays and the loss warns once if
the targets pile up on its edges.

Evaluation: the deterministic policy (``agent.policy_eval``: mu(s), or the tanh-Gaussian's median) on fixed start
states, ``--eval-episodes`` episodes reset with seeds ``EVAL_SEED + i``, the same for every run, learner and training
seed; every ``--eval-every`` frames (0: only at the end) and at the end. A tqdm progress bar goes to stderr; the last
stdout line is JSON: task, agent, seed, frames, updates, final_return (mean episode return of the final evaluation),
final_return_std, eval_returns, evals ([frames, mean return] of each evaluation), train_return_last10 (the mean of
the last 10 training episodes' returns), updates_per_s (updates over the seconds spent sampling, updating and
writing priorities), frames_per_s (over the whole loop), wall_s, nonfinite_updates, reference (``TASKS``' published
numbers, when the task has them) and config (the settings that differ from the arena's).

A task that is not a Gymnasium id, or whose action space is not a bounded Box (or observation space not a flat Box),
is refused in one line on stderr, exit status 2. docs/gym_baseline.md has the reference numbers and their sources.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from collections.abc import Callable

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from nav.agents import ALGOS, make_agent, update
from nav.losses.d4pg import categorical_support
from nav.replay import NStepWriter, anneal_beta, make_replay_buffer
from nav.resources import config_dir
from nav.train import quiet_library_logs

#: the first reset seed of the evaluation episodes: the same start states for every run (training seeds are small)
EVAL_SEED = 1_000_000

#: tasks with a known reward range (for PDDRL's support) and published reference numbers (docs/gym_baseline.md).
#: "reference": algorithm -> (mean, std, training steps), rl-baselines3-zoo benchmark.md (deterministic policy,
#: mean +- std of the episode return over ~150 000 evaluation steps of one trained agent).
TASKS: dict[str, dict] = {
    "Pendulum-v1": {
        # r = -(theta^2 + 0.1 theta_dot^2 + 0.001 u^2), theta in [-pi, pi], |theta_dot| <= 8, |u| <= 2
        "reward_range": (-(math.pi**2 + 0.1 * 8**2 + 0.001 * 2**2), 0.0),
        "reference": {
            "sac": (-156.995, 88.714, 20_000),
            "ddpg": (-152.099, 94.282, 20_000),
            "td3": (-151.855, 90.227, 20_000),
            "tqc": (-151.340, 87.893, 20_000),  # Pendulum-v0 row of an earlier benchmark.md
        },
        "family": {"sac": "sac", "pdsrl": "tqc", "ddpg": "ddpg", "pddrl": "ddpg"},
    },
    "InvertedPendulum-v5": {
        # +1 for every step the pole stays up (v5: reward = not terminated); 1000 steps at most
        "reward_range": (0.0, 1.0),
        "reference": {"solved": (950.0, None, None), "max": (1000.0, None, None)},  # gymnasium's reward_threshold
        "family": {},
    },
}


def refuse(msg: str) -> None:
    """One line on stderr, exit status 2."""
    print(f"gym_baseline: {msg}", file=sys.stderr)
    raise SystemExit(2)


def make_task(task: str) -> Callable[[], object]:
    """A constructor of the Gymnasium env ``task`` after checking it once; refuses (exit 2) a task it cannot use."""
    import gymnasium as gym

    try:
        env = gym.make(task)
    except gym.error.Error as e:
        refuse(f"{task!r} is not a Gymnasium task this install can make ({type(e).__name__}: {e})")
    except (ImportError, ModuleNotFoundError) as e:  # e.g. a MuJoCo task without gymnasium[mujoco]'s imageio
        refuse(f"{task!r} needs a package that is not installed ({e}); for MuJoCo tasks: pip install "
               f"\"gymnasium[mujoco]\"")
    check_spaces(task, env)
    env.close()
    return lambda: gym.make(task)


def check_spaces(task: str, env) -> None:
    """Refuse (exit 2) an env whose action space is not a bounded Box or whose observation space is not a flat Box."""
    from gymnasium import spaces

    act, obs = env.action_space, env.observation_space
    if not isinstance(act, spaces.Box):
        refuse(f"{task} has a {act} action space; only Box action spaces are supported")
    if not (np.isfinite(act.low).all() and np.isfinite(act.high).all()) or len(act.shape) != 1:
        refuse(f"{task}'s action space {act} is not a bounded 1-D Box (the actors squash tanh onto its bounds)")
    if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
        refuse(f"{task} has a {obs} observation space; only flat (1-D) Box observations are supported")


def load_config(agent: str, prioritized: bool, overrides: list[str]) -> DictConfig:
    """The project's defaults for ``agent`` (configs/agent, optim/default, replay/uniform) + ``overrides``."""
    cdir = config_dir()
    replay = OmegaConf.load(cdir / "replay" / "uniform.yaml")
    replay.prioritized = bool(prioritized)
    cfg = OmegaConf.create({
        "agent": OmegaConf.load(cdir / "agent" / f"{agent}.yaml"),
        "optim": OmegaConf.load(cdir / "optim" / "default.yaml"),
        "replay": replay,
        "collector": {"init_random_frames": int(OmegaConf.load(cdir / "collector" / "default.yaml").init_random_frames)},
    })
    for item in overrides:
        if "=" not in item:
            refuse(f"override {item!r} is not key=value")
    cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(overrides)))  # OmegaConf's grammar: 1e-3, [64, 64], null
    # the optim config interpolates lr_* from ${optim.lr}; resolve now so a plain dict can be printed
    OmegaConf.resolve(cfg)
    return cfg


def box_spec(space) -> Bounded:
    """The torchrl Bounded spec of a Gymnasium Box action space (float32)."""
    low = torch.as_tensor(np.asarray(space.low, dtype=np.float32))
    high = torch.as_tensor(np.asarray(space.high, dtype=np.float32))
    return Bounded(low, high, shape=low.shape, dtype=torch.float32)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def to_obs(obs) -> torch.Tensor:
    return torch.as_tensor(np.asarray(obs, dtype=np.float32)).reshape(1, -1)


@torch.no_grad()
def evaluate(policy, env_fn: Callable, episodes: int, device, seed0: int = EVAL_SEED) -> list[float]:
    """Episode returns of the deterministic ``policy`` from the start states of resets seeded seed0 .. seed0 + n - 1."""
    env = env_fn()
    returns = []
    try:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for i in range(episodes):
                obs, _ = env.reset(seed=seed0 + i)
                ret, done = 0.0, False
                while not done:
                    a = policy(TensorDict({"observation": to_obs(obs).to(device)}, [1])).get("action")
                    obs, r, term, trunc, _ = env.step(a[0].cpu().numpy().astype(env.action_space.dtype))
                    ret += float(r)
                    done = term or trunc
                returns.append(ret)
    finally:
        env.close()
    return returns


def run(env_fn: Callable, cfg: DictConfig, *, frames: int, seed: int = 0, eval_episodes: int = 10,
        eval_every: int = 5000, device: str = "cpu", progress: bool = True, desc: str = "") -> dict:
    """Train ``cfg.agent`` for ``frames`` environment steps of ``env_fn()`` and evaluate it (module docstring).

    ``env_fn``: a Gymnasium env constructor (a bounded Box action space, a flat Box observation space). Returns
    the result dict of the JSON line (less task / reference), with the trained ``agent`` under "_agent"."""
    seed_everything(seed)
    device = torch.device(device)
    env = env_fn()
    check_spaces(desc or "the task", env)
    spec = box_spec(env.action_space)
    cfg = cfg.copy()
    cfg.agent.obs_dim = int(env.observation_space.shape[0])
    agent = make_agent(cfg, spec, device=device)
    batch_size = int(cfg.optim.batch_size)
    rb = make_replay_buffer(cfg.replay, batch_size=batch_size, device=str(device))
    writer = NStepWriter(rb, agent.n_steps, agent.gamma)
    utd = float(cfg.optim.utd_ratio)
    init_random = int(cfg.collector.init_random_frames)
    learn_from = max(init_random, batch_size)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    is_init = torch.ones(1, 1, dtype=torch.bool)
    carry = TensorDict({}, [1])  # the OU noise state between steps, as a collector carries it
    ep_ret, train_returns, evals = 0.0, [], []
    updates = nonfinite = 0
    t_update, owed = 0.0, 0.0
    t0 = time.perf_counter()
    pbar = tqdm(total=frames, disable=not progress, unit="frame", dynamic_ncols=True, desc=desc, file=sys.stderr)
    for frame in range(1, frames + 1):
        obs_t = to_obs(obs)
        if frame <= init_random:
            action = torch.as_tensor(env.action_space.sample(), dtype=torch.float32).reshape(1, -1)
        else:
            td = carry.update({"observation": obs_t.to(device), "is_init": is_init.to(device)})
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                td = agent.policy_explore(td)
            action = td.get("action").cpu()
            carry = td.exclude("observation", "action", "is_init", "loc", "scale")
        next_obs, r, term, trunc, _ = env.step(action[0].numpy().astype(env.action_space.dtype))
        ep_ret += float(r)
        flags = {k: torch.tensor([[bool(v)]]) for k, v in (("terminated", term), ("truncated", trunc),
                                                            ("done", term or trunc))}
        step = TensorDict({"observation": obs_t, "action": action,
                           "next": {"observation": to_obs(next_obs), "reward": torch.tensor([[float(r)]]), **flags}},
                          [1])
        writer.extend(step.unsqueeze(1))  # [robots=1, T=1]: the n-step transform keeps its window per robot
        if term or trunc:
            train_returns.append(ep_ret)
            ep_ret = 0.0
            obs, _ = env.reset()
            is_init = torch.ones(1, 1, dtype=torch.bool)
            carry = TensorDict({}, [1])
        else:
            obs = next_obs
            is_init = torch.zeros(1, 1, dtype=torch.bool)
        if frame >= learn_from and len(rb) >= batch_size:
            anneal_beta(rb, cfg.replay, frame, frames)
            owed += utd
            t1 = time.perf_counter()
            while owed >= 1.0:
                owed -= 1.0
                sample = rb.sample()
                m = update(agent, sample)
                if not bool(m.get("finite", True)):
                    nonfinite += 1
                    continue
                if cfg.replay.prioritized:
                    rb.update_tensordict_priority(sample)
                updates += 1
            t_update += time.perf_counter() - t1
        if eval_every and frame % eval_every == 0 and frame < frames:
            mean = float(np.mean(evaluate(agent.policy_eval, env_fn, eval_episodes, device)))
            evals.append([frame, mean])
            tqdm.write(f"[gym_baseline] {desc} frame {frame}: eval return {mean:.1f}", file=sys.stderr)
        pbar.update(1)
        if frame % 200 == 0 and train_returns:
            pbar.set_postfix(ep_return=f"{train_returns[-1]:.1f}", updates=updates, refresh=False)
    wall = time.perf_counter() - t0
    pbar.close()
    env.close()
    final = evaluate(agent.policy_eval, env_fn, eval_episodes, device)
    evals.append([frames, float(np.mean(final))])
    return {
        "frames": frames,
        "updates": updates,
        "final_return": float(np.mean(final)),
        "final_return_std": float(np.std(final)),
        "eval_returns": [round(x, 3) for x in final],
        "eval_seeds": [EVAL_SEED, EVAL_SEED + eval_episodes - 1],
        "evals": evals,
        "train_episodes": len(train_returns),
        "train_return_last10": float(np.mean(train_returns[-10:])) if train_returns else None,
        "updates_per_s": updates / t_update if t_update > 0 else 0.0,
        "frames_per_s": frames / wall,
        "wall_s": wall,
        "nonfinite_updates": nonfinite,
        "_agent": agent,
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", default="Pendulum-v1", help="a Gymnasium id with a Box action space")
    p.add_argument("--agent", default="sac", help="ddpg | sac | pddrl | pdsrl (a _p name = --prioritized)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=20_000, help="environment steps")
    p.add_argument("--prioritized", action="store_true", help="prioritized replay (configs/replay/prioritized.yaml)")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--eval-every", type=int, default=5000, help="frames between evaluations (0: only the final one)")
    p.add_argument("--device", default="cpu", help="cpu | cuda | auto")
    p.add_argument("--threads", type=int, default=1, help="torch threads (small nets, one env: 1 is as fast)")
    p.add_argument("--v-range", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                   help="PDDRL's support [v_min, v_max] (default: Acme's rule from TASKS' reward range)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    p.add_argument("overrides", nargs="*", help="dotted config overrides, e.g. agent.tau=0.005 optim.lr=1e-3")
    args = p.parse_args(argv)
    quiet_library_logs()  # torchrl's INFO lines would land on stdout, above the JSON line

    name = args.agent
    prioritized = args.prioritized or name.endswith("_p")
    algo = name.removesuffix("_p")
    if algo not in ALGOS:
        refuse(f"--agent {name!r} is not one of {', '.join(ALGOS)} (or their _p variants)")
    if args.frames <= 0 or args.eval_episodes <= 0:
        refuse("--frames and --eval-episodes must be positive")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = "cuda" if args.device == "auto" and torch.cuda.is_available() else args.device.replace("auto", "cpu")
    env_fn = make_task(args.task)
    cfg = load_config(algo, prioritized, args.overrides)
    info = TASKS.get(args.task, {})
    if algo == "pddrl":
        set_by_user = any(o.startswith(("agent.v_min=", "agent.v_max=")) for o in args.overrides)
        if args.v_range is not None:
            cfg.agent.v_min, cfg.agent.v_max = args.v_range
        elif not set_by_user and "reward_range" in info:
            cfg.agent.v_min, cfg.agent.v_max = categorical_support(*info["reward_range"], float(cfg.agent.gamma))
        elif not set_by_user:
            tqdm.write(f"[gym_baseline] {args.task}: no known reward range; PDDRL keeps the support "
                       f"[{cfg.agent.v_min}, {cfg.agent.v_max}] (set --v-range LO HI)", file=sys.stderr)
    out = run(env_fn, cfg, frames=args.frames, seed=args.seed, eval_episodes=args.eval_episodes,
              eval_every=args.eval_every, device=device, progress=not args.no_progress, desc=f"{name}/{args.task}")
    agent = out.pop("_agent")
    a = cfg.agent
    config = {"n_steps": int(a.n_steps), "gamma": float(a.gamma), "tau": float(a.tau), "lr": float(cfg.optim.lr),
              "batch_size": int(cfg.optim.batch_size), "hidden": list(a.hidden),
              "precision": agent.precision, "compile": agent.compile}
    if algo == "pddrl":
        config["v_range"] = [float(a.v_min), float(a.v_max)]
    if algo in ("sac", "pdsrl"):
        config["target_entropy"] = float(agent.loss_module.target_entropy)
    ref = info.get("reference", {})
    family = info.get("family", {}).get(algo)
    result = {"task": args.task, "agent": name, "seed": args.seed, "prioritized": prioritized, **out,
              "config": config, "overrides": list(args.overrides),
              "reference": ({"algo": family, "mean": ref[family][0], "std": ref[family][1], "steps": ref[family][2],
                             "source": "rl-baselines3-zoo benchmark.md"} if family in ref else
                            {k: v[0] for k, v in ref.items()} or None)}
    print(json.dumps(result), flush=True)
    return result


if __name__ == "__main__":
    main()
