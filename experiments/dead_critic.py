"""How did DDPG S4 seed 1's critic die? A per-update trace of its ReLUs, gradients and Adam steps.

(experiments/FINDINGS.md, "DDPG on S4, SAC on S2 and S3, seed 1": the sweep's one run whose critic's last hidden
layer died, between 3 200 and 4 000 frames, so that Q(s, a) = its output bias for every input.)

Usage: python -m experiments.dead_critic [--agent ddpg] [--scenario s4] [--seed 1] [--frames 4400]
                                         [--probe-rows 2048] [--out trace.csv] [override ...]
       python -m experiments.dead_critic --summarize trace.csv [trace.csv ...] [--plot out.png]
                                         (a markdown table of the traces; with --plot, live units and saturation vs update)

It trains the run again from scratch exactly as the sweep did (``nav.train.train`` with the sweep's config: one
learner thread, fp32, the same seed; the training log reproduces the sweep's rows to the printed digit), with
``nav.agents.update`` wrapped so that after every gradient step it records, without changing any state:

- ``live1..3``: how many of each hidden layer's 256 ReLUs fire on at least one row of a fixed probe (the first
  ``--probe-rows`` (s, a) rows the learner sampled: the random-action frames), and ``live3_batch`` on the batch;
- ``loss_value``, ``td_abs_max``, ``n_collision`` / ``n_goal`` (rows of the batch with reward < 0 / > 0);
- ``gnorm``: the critic's gradient norm; ``gnorm_b3``: that of the last hidden layer's bias;
- ``db3_mean`` / ``db3_down``: the Adam step of that bias (mean change, and how many of its units moved down),
  ``dw_out_mean``: the mean change of the output weights;
- ``w_out_pos``: how many output weights are > 0, ``b_out``: the output bias, ``q_spread`` on the probe;
- at the probe's states with the actor's own action a = mu(s), the one its gradient comes through: ``live3_mu``,
  ``sat`` (``nav.agents.actor_saturation``) and ``coherence`` of dQ/da (``nav.diagnostics.critic_coherence``, 256 states:
  1 when every state pushes the actor the same way, ~0.06 for independent directions).

The first update at which ``live3`` reaches 0 is reported in the last line (JSON), with the trace's path.
Only the measurement: no default changes on it.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
import tempfile
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

import nav.agents
from nav.diagnostics import critic_coherence
from nav.train import train

ROOT = Path(__file__).resolve().parents[1]


def critic_parts(loss):
    """(the critic module, its trained parameters) for the scalar / categorical critics (DDPG, PDDRL)."""
    if not hasattr(loss, "value_network"):
        raise SystemExit("dead_critic.py: only the DDPG family (one critic: ddpg, ddpg_p, pddrl, pddrl_p)")
    return loss.value_network, loss.value_network_params


def hidden_activations(loss, obs: torch.Tensor, action: torch.Tensor) -> list[torch.Tensor]:
    """The critic's hidden ReLU outputs [B, 256] per layer, and its output, for the rows (obs[i], action[i])."""
    net, params = critic_parts(loss)
    acts: list[torch.Tensor] = []
    hooks = [m.register_forward_hook(lambda _m, _i, out: acts.append(out.detach()))
             for m in net.modules() if isinstance(m, torch.nn.ReLU)]
    try:
        with torch.no_grad(), params.to_module(net):
            out = net.module(obs, action)
    finally:
        for h in hooks:
            h.remove()
    return [*acts, out.detach()]


MILESTONES = (1, 50, 200, 500, 1000, 1500, 2500, 3500)


def summarize(path: Path) -> dict:
    """The milestones of one trace: live3 at fixed updates, the first update with live3 <= 10 % (26 units) and = 0,
    and where the units were lost: the summed one-update drops of live3 in updates whose batch holds a collision
    row (reward < 0) vs the rest, and in updates with a small (< 0.01) vs large (> 1) critic gradient norm."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if "live3" not in (reader.fieldnames or []):
            raise SystemExit(f"dead_critic.py --summarize: {path} is not a trace (no live3 column)")
        rows = [{k: float(v) for k, v in r.items()} for r in reader]
    live = [r["live3"] for r in rows]
    drop = [0.0] + [max(0.0, a - b) for a, b in itertools.pairwise(live)]
    first = lambda cond: next((int(r["update"]) for r in rows if cond(r)), None)  # noqa: E731
    lost = lambda cond: int(sum(d for d, r in zip(drop, rows, strict=True) if cond(r)))  # noqa: E731
    return {"trace": path.stem, "updates": len(rows),
            **{f"live3@{u}": int(live[u - 1]) for u in MILESTONES if u <= len(rows)},
            "<=10%_at": first(lambda r: r["live3"] <= 25.6), "zero_at": first(lambda r: r["live3"] == 0),
            "collision_updates_%": round(100 * sum(r["n_collision"] > 0 for r in rows) / len(rows), 1),
            "lost_with_collision": lost(lambda r: r["n_collision"] > 0), "lost_without": lost(lambda r: r["n_collision"] == 0),
            "lost_gnorm<0.01": lost(lambda r: r["gnorm"] < 0.01), "lost_gnorm>1": lost(lambda r: r["gnorm"] > 1),
            **(mu_columns(rows) if "live3_mu" in rows[0] else {"sat_at": None})}


def mu_columns(rows: list[dict]) -> dict:
    """At the actor's own actions: when the actor saturated (sat >= 0.99 first), from which update on no unit of
    the last hidden layer fires at any (s, mu(s)) (so that the actor's gradient is exactly 0; None if one still
    does at the end), the units live there at the end, the saturation at the end, the mean coherence of dQ/da."""
    last_live = max((int(r["update"]) for r in rows if r["live3_mu"] > 0), default=0)
    return {"sat_at": next((int(r["update"]) for r in rows if r["sat"] >= 0.99), None),
            "mu_dead_from": last_live + 1 if last_live < len(rows) else None,
            "live3_mu_end": int(rows[-1]["live3_mu"]), "sat_end": round(rows[-1]["sat"], 3),
            "coherence_mean": round(sum(r["coherence"] for r in rows) / len(rows), 2)}


def plot_traces(paths: list[Path], out: Path) -> None:
    """Per trace: the last hidden layer's live units on the probe (solid) and at the actor's actions (dashed), and
    the actor's saturation, against the update."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, height_ratios=(2, 1))
    for i, path in enumerate(paths):
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        u = [int(r["update"]) for r in rows]
        color = f"C{i}"
        top.plot(u, [int(r["live3"]) for r in rows], color=color, lw=1, label=path.stem.removeprefix("trace_"))
        if "live3_mu" in rows[0]:
            top.plot(u, [int(r["live3_mu"]) for r in rows], color=color, lw=1, ls="--")
            bottom.plot(u, [float(r["sat"]) for r in rows], color=color, lw=1)
    top.set_ylabel("live ReLUs, last hidden layer (of 256)\nsolid: probe (s, a); dashed: (s, mu(s))")
    top.legend(fontsize=7)
    bottom.set_ylabel("actor saturation\n(|mu| > 0.99)")
    bottom.set_xlabel("update")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    if "--summarize" in sys.argv:
        args = sys.argv[sys.argv.index("--summarize") + 1:]
        plot = Path(args.pop(args.index("--plot") + 1)) if "--plot" in args else None
        paths = [Path(t) for t in args if t != "--plot"]
        table = [summarize(t) for t in paths]
        if plot:
            plot_traces(paths, plot)
        keys = list(dict.fromkeys(k for t in table for k in t))
        print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
        for t in table:
            print("| " + " | ".join("–" if t.get(k) is None else str(t[k]) for k in keys) + " |")
        return

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agent", default="ddpg")
    p.add_argument("--scenario", default="s4")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--frames", type=int, default=4400)
    p.add_argument("--probe-rows", type=int, default=2048)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("overrides", nargs="*", help="more nav.train overrides, for a counterfactual (e.g. optim.eps=1e-5)")
    a = p.parse_args()
    out = a.out or ROOT / "experiments/results/dead_critic" / f"trace_{a.agent}_{a.scenario}_seed{a.seed}.csv"
    out.parent.mkdir(parents=True, exist_ok=True)

    overrides = ["setup=paper", f"agent={a.agent}", f"scenario={a.scenario}", f"seed={a.seed}",
                 f"collector.total_frames={a.frames}",
                 "collector.learner_threads=1", "progress=false", "eval.final_trials_per_target=1",
                 "eval.final_sampled=false", *a.overrides]
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("train", overrides=overrides)

    real_update = nav.agents.update
    probe: list = []
    rows: list[dict] = []

    def traced_update(agent, batch):
        loss = agent.loss_module
        _, params = critic_parts(loss)
        if sum(b.shape[0] for b in probe) < a.probe_rows:
            probe.append(batch.select("observation", "action").clone())
        b3_key = ("module", "4", "bias")  # the last hidden layer (module.6 is the output layer)
        before = {k: params.get(k).detach().clone() for k in (b3_key, ("module", "6", "weight"))}
        m = real_update(agent, batch)
        pr = torch.cat(probe)[: a.probe_rows]
        acts = hidden_activations(loss, pr["observation"], pr["action"])
        batch_acts = hidden_activations(loss, batch["observation"], batch["action"])
        with torch.no_grad():
            mu = agent.policy_eval(pr.select("observation")).get("action")
        live3_mu = int((hidden_activations(loss, pr["observation"], mu)[2] > 0).any(0).sum())
        grads = [g for g in params.values(include_nested=True, leaves_only=True) if g.grad is not None]
        b3, w_out = params.get(b3_key), params.get(("module", "6", "weight"))
        q = acts[-1][..., 0] if acts[-1].shape[-1] == 1 else acts[-1].softmax(-1) @ loss.support
        reward = batch.get(("next", "reward")).reshape(-1)
        db3 = b3.detach() - before[b3_key]
        rows.append({
            "update": len(rows) + 1,
            **{f"live{i + 1}": int((h > 0).any(0).sum()) for i, h in enumerate(acts[:-1])},
            "live3_batch": int((batch_acts[2] > 0).any(0).sum()),
            "loss_value": float(m["loss_value"]),
            "td_abs_max": float(batch.get("td_error").abs().max()),
            "n_collision": int((reward < 0).sum()),
            "n_goal": int((reward > 0).sum()),
            "gnorm": float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g.grad) for g in grads]))),
            "gnorm_b3": float(torch.linalg.vector_norm(b3.grad)) if b3.grad is not None else 0.0,
            "db3_mean": float(db3.mean()),
            "db3_down": int((db3 < 0).sum()),
            "dw_out_mean": float((w_out.detach() - before[("module", "6", "weight")]).mean()),
            "w_out_pos": int((w_out > 0).sum()),
            "b_out": float(params.get(("module", "6", "bias")).detach().reshape(-1)[0]),
            "q_spread": float(q.max() - q.min()),
            "live3_mu": live3_mu,
            "sat": nav.agents.actor_saturation(agent, pr),
            "coherence": critic_coherence(agent, pr["observation"][:256]),
        })
        return m

    nav.agents.update = traced_update
    try:
        with tempfile.TemporaryDirectory() as tmp:
            summary = train(cfg, Path(tmp) / "run")
            log = (Path(tmp) / "run" / "metrics.csv").read_text()
    finally:
        nav.agents.update = real_update

    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows({k: f"{v:.5g}" if isinstance(v, float) else v for k, v in r.items()} for r in rows)  # 5 digits: half the file
    out.with_name(out.stem + "_metrics.csv").write_text(log)
    dead = next((r["update"] for r in rows if r["live3"] == 0), None)
    print(json.dumps({"agent": a.agent, "scenario": a.scenario, "seed": a.seed, "frames": a.frames,
                      "updates": len(rows), "live3_zero_at_update": dead, "critic_dead_at": summary.get("critic_dead_at"),
                      "trace": str(out)}))


if __name__ == "__main__":
    main()
