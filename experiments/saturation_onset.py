"""When does a DDPG-family actor saturate, and is the critic's action gradient the cause?

(experiments/FINDINGS.md)

Usage: python -m experiments.saturation_onset [--agents ddpg pddrl] [--scenario s3] [--seeds 0 1 2]
                                             [--frames 1200] [--updates 1000] [--every 25] [--actor-delay 0]
                                             [--out results.jsonl]

Every DDPG-family run of the sweep logs ``actor_saturation`` 1.0 in its first metrics row (400 updates), long
before a goal's value can have reached the critic. This reproduces that start offline and measures it finely: a
fresh agent (``make_agent`` with the run's config: Adam lr 5e-4, final layers U(+-3e-3), batch 256) learns from a
replay that holds only the uniform-random frames that ``collector.init_random_frames`` gives a run (``--frames``,
collected by 4 robots with ``make_env`` and written through the run's ``NStepWriter``), with ``nav.agents.update``
as ``nav.train`` calls it. Every ``--every`` updates, on a fixed probe of 256 stored observations, it prints

- ``sat``: the share of the entries of mu(s) with |mu| > 0.99 (``nav.agents.actor_saturation``);
- ``preact``: the mean |pre-tanh output| of the actor (tanh' < 1e-3 from |x| = 4.1 on);
- ``coherence``: || mean_s g(s) || / mean_s || g(s) || of the critic's action gradient g(s) = dQ(s, a)/da at
  a = mu(s) (``nav.diagnostics.critic_coherence``): 1 when every state pushes the actor the same way,
  ~1/sqrt(256) = 0.06 for independent directions;
- ``q_range``: the spread max_a Q - min_a Q over a 11 x 11 action grid, averaged over the probe (how much the
  critic cares about the action at all).

``--actor-delay K`` freezes the actor (its optimiser's lr is 0) for the first K updates while the critic learns,
a probe of the reading that the untrained critic's coherent gradient is what drives the actor into tanh's tail.
Only the measurement: no default changes on it. The last line per (agent, seed) is JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torchrl.data import Bounded

from nav.agents import actor_saturation, make_agent, update
from nav.diagnostics import action_grid, critic_coherence, observation_td, q_values, replay_probe
from nav.envs import make_env
from nav.envs.knobs import env_knobs
from nav.replay import NStepWriter, make_replay_buffer
from nav.train import seed_everything

ROOT = Path(__file__).resolve().parents[1]


def random_replay(cfg, frames: int, seed: int):
    """A replay holding ``frames`` uniform-random transitions of 4 robots, as a run's first batches give it."""
    rb = make_replay_buffer(cfg.replay, batch_size=int(cfg.optim.batch_size), device="cpu")
    writer = NStepWriter(rb, int(cfg.agent.get("n_steps", 1) or 1), float(cfg.agent.gamma))
    env = make_env(str(cfg.scenario.name), num_envs=4, seed=seed, **env_knobs(cfg))
    td = env.rollout(frames // 4, break_when_any_done=False)  # no policy: the spec's uniform random action
    writer.extend(td)
    env.close()
    return rb


def actor_preact(agent, obs: torch.Tensor) -> torch.Tensor:
    """The deterministic actor's output before tanh (``DeterministicActorNet.preactivation``)."""
    loss = agent.loss_module
    with torch.no_grad(), loss.actor_network_params.to_module(loss.actor_network):
        return loss.actor_network.module.preactivation(obs)


def q_range(agent, obs: torch.Tensor, grid: int = 11) -> float:
    """max_a Q(s, a) - min_a Q(s, a) over a ``grid`` x ``grid`` lattice of the action box, averaged over ``obs``."""
    actions = action_grid(grid)
    with torch.no_grad():
        q = q_values(agent.loss_module, obs, actions)
    return float((q.max(1).values - q.min(1).values).mean())


def run(agent_name: str, scenario: str, seed: int, a) -> dict:
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=["setup=paper", f"agent={agent_name}", f"scenario={scenario}", f"seed={seed}",
                                          "device=cpu", "optim.precision=fp32"])
    seed_everything(seed)
    agent = make_agent(cfg, Bounded(-1.0, 1.0, shape=(2,)))
    rb = random_replay(cfg, a.frames, seed)
    n = len(rb)
    probe = replay_probe(rb, 256, seed)["observation"]
    actor_opt = agent.optimizers["actor"]
    lrs = [pg["lr"] for pg in actor_opt.param_groups]
    trace = []
    for u in range(a.updates + 1):
        if u % a.every == 0:
            row = {"update": u,
                   "sat": round(actor_saturation(agent, observation_td(probe)), 3),
                   "preact": round(float(actor_preact(agent, probe).abs().mean()), 2),
                   "coherence": round(critic_coherence(agent, probe), 3),
                   "q_range": round(q_range(agent, probe), 3)}
            trace.append(row)
            print(json.dumps({"agent": agent_name, "seed": seed, **row}), flush=True)
        if u == a.updates:
            break
        for pg, lr in zip(actor_opt.param_groups, lrs, strict=True):
            pg["lr"] = 0.0 if u < a.actor_delay else lr
        update(agent, rb.sample())
    onset = next((r["update"] for r in trace if r["sat"] >= 0.99), None)
    return {"agent": agent_name, "scenario": scenario, "seed": seed, "frames": a.frames, "rows": n,
            "actor_delay": a.actor_delay, "updates": a.updates, "saturated_from_update": onset,
            "final": trace[-1], "trace": trace}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", nargs="+", default=["ddpg", "pddrl"])
    ap.add_argument("--scenario", default="s3")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=1200)
    ap.add_argument("--updates", type=int, default=1000)
    ap.add_argument("--every", type=int, default=25)
    ap.add_argument("--actor-delay", type=int, default=0)
    ap.add_argument("--out", default=None, help="append each (agent, seed)'s JSON line to this file")
    a = ap.parse_args()
    torch.set_num_threads(1)
    for name in a.agents:
        for seed in a.seeds:
            res = run(name, a.scenario, seed, a)
            print(json.dumps({k: v for k, v in res.items() if k != "trace"}), flush=True)
            if a.out:
                with open(a.out, "a") as f:
                    f.write(json.dumps(res) + "\n")


if __name__ == "__main__":
    main()
