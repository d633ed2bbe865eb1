"""How far from the goal has the goal's value reached the critic? (why most S1 runs of the paper setup score 0 %)

Usage: python -m experiments.value_front <run dir> [<run dir> ...] [--ranges 1.8] [--replay] [--out results.jsonl]

The reward is sparse (docs/design.md §2: +200 at the goal, -20 at a collision, 0 otherwise), so the critic learns the goal's
value where a goal was reached and can only pass it backwards one bootstrap at a time: each Bellman backup of
``Q(s) <- r + gamma^k Q_target(s')`` moves the value k steps (k = 1 for DDPG / SAC, up to n_steps = 5 for the
distributional agents), and the target network follows the online one with a time constant of 1 / tau = 1 000
updates (tau = 1e-3, docs/design.md §4). So after U updates the value has moved about k * U * tau control steps from the
goal: ~30 steps (~0.75 m at the policies' ~0.025 m per step) for a 1-step agent at S1's 30 000 updates, ~150
steps for a 5-step one. The S1 evaluation targets are 2.1 m from the start.

For each run's final checkpoint this evaluates the critic (``nav.diagnostics.q_values``: the scalar Q, the
categorical mean, or the min over the twin critics) at synthetic states of an open field: every lidar beam at
``--ranges`` metres, heading error 0, distance d to the goal on a grid from the goal radius to 3 m, and the best
action on a 21 x 21 grid of the action box. It prints V(d) = max_a Q(s_d, a) and the **front**: the largest d at
which V(d) is still above half of V at the goal radius (linearly interpolated). Beyond the front the critic is
nearly flat, so the actor's gradient there carries almost no information about the goal. It also prints the
**drop** V(0.26) - V(1.5), the value the critic gives to being 1.24 m closer (a correct 5-step critic at 0.025 m per
step: about 200 (1 - 0.99^50) = 79; one that bootstraps 5-step returns with gamma, the authors' bug: about
200 (1 - 0.99^10) = 19), and the actor's mean action mu(s) over the probe states (the goal straight ahead). The last
line per run is JSON (``front_m``, ``drop``, ``mu``, ``v`` at each distance, the run's final evaluation success).

``--replay`` (a ``last.pt`` that holds its replay, ``checkpoint.save_replay``) also checks the critic on the real
transitions: Q(s, a) of up to 20 000 stored rows, by distance to the goal, the share of rows above the largest
possible return (+200: a goal is the only positive reward, and it ends the episode), and Q on the rows whose
n-step window ends at a goal, whose target is exactly their reward (~196-200, no bootstrap). A critic that
values the states just outside the goal radius above the goal itself makes orbiting the goal better than
reaching it, by its own account ("a value bubble": experiments/FINDINGS.md, S2-S4).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from nav.diagnostics import action_grid, load_agent, mean_by_distance, observation_td, q_at, q_values

DISTANCES = torch.arange(0.26, 3.001, 0.02)
SHOWN = (0.26, 0.4, 0.6, 1.0, 1.5, 2.0, 2.5, 3.0)


def probe_states(ranges: float) -> torch.Tensor:
    """The open-field states: every beam at ``ranges`` m, the goal straight ahead at each of DISTANCES: [n, 26]."""
    n = len(DISTANCES)
    return torch.cat([torch.full((n, 24), ranges), DISTANCES[:, None], torch.zeros(n, 1)], -1)


def value_by_distance(loss, ranges: float, grid: int = 21) -> torch.Tensor:
    """V(d) = max over a grid of actions of Q at the open-field state at distance d (heading 0): [len(DISTANCES)]."""
    with torch.no_grad():
        return q_values(loss, probe_states(ranges), action_grid(grid)).max(1).values


def mean_action(agent, ranges: float) -> torch.Tensor:
    """The evaluation policy's action mu(s), averaged over the open-field probe states: [2] (a_v, a_w)."""
    with torch.no_grad():
        return agent.policy_eval(observation_td(probe_states(ranges))).get("action").mean(0)


def front(v: torch.Tensor) -> float:
    """The largest distance at which v is still >= v[0] / 2 (v[0]: at the goal radius), interpolated."""
    half = float(v[0]) / 2
    above = (v >= half).nonzero().flatten()
    last = int(above.max()) if len(above) else 0
    if last + 1 >= len(v):
        return float(DISTANCES[-1])
    d0, d1, v0, v1 = (float(DISTANCES[last]), float(DISTANCES[last + 1]), float(v[last]), float(v[last + 1]))
    return d0 + (d1 - d0) * (v0 - half) / (v0 - v1) if v0 != v1 else d0


RETURN_MAX = 200.0  # docs/design.md §2: +200 at the goal (terminal), -20 at a collision (terminal), 0 otherwise


def replay_check(loss, replay: dict, rows: int = 20000) -> dict:
    """Q(s, a) on stored transitions (see the module docstring): mean Q per distance bin, share above +200, and
    Q against the reward on the rows that end at a goal."""
    store, n = replay["_storage"]["_storage"], int(replay["_storage"]["_len"])
    idx = torch.randperm(n, generator=torch.Generator().manual_seed(0))[:rows]
    obs, act = store["observation"][idx], store["action"][idx]
    with torch.no_grad():
        q = torch.cat([q_at(loss, o, a) for o, a in zip(obs.split(4096), act.split(4096), strict=True)])
    dist = obs[:, 24]
    goal_rows = (store["next.terminated"][:n, 0] & (store["next.reward"][:n, 0] > 150)).nonzero().flatten()
    with torch.no_grad():
        q_goal = q_at(loss, store["observation"][goal_rows], store["action"][goal_rows])
    out = {"rows": int(len(idx)), "q_above_max_frac": round(float((q > RETURN_MAX).float().mean()), 4),
           "q_by_distance": {k: round(v, 1) for k, v in mean_by_distance(q, dist).items()},
           "goal_rows": int(len(goal_rows))}
    near = store["observation"][:n, 24] < 0.5  # every stored row within 0.5 m of its goal, and how many end there
    out["near_rows"], out["near_rows_terminal"] = int(near.sum()), int((near & store["next.terminated"][:n, 0]).sum())
    if len(goal_rows):
        out["goal_rows_q_median"] = round(float(q_goal.median()), 1)
        out["goal_rows_reward_mean"] = round(float(store["next.reward"][goal_rows, 0].mean()), 1)
    return out


def study(run: Path, ranges: float, replay: bool = False) -> dict:
    agent, cfg, ckpt = load_agent(run, prefer=("last.pt",) if replay else ("final.pt", "last.pt"))
    v = value_by_distance(agent.loss_module, ranges)
    summary = run / "summary.json"
    success = json.loads(summary.read_text()).get("final_eval", {}).get("success") if summary.exists() else None
    idx = [int(torch.argmin((DISTANCES - d).abs())) for d in SHOWN]
    out = {"run": str(run), "agent": cfg.agent.name, "scenario": cfg.scenario.name, "seed": int(cfg.seed),
           "frames": int(ckpt["frames"]), "eval_success": success, "front_m": round(front(v), 2),
           "drop": round(float(v[0] - v[int(torch.argmin((DISTANCES - 1.5).abs()))]), 1),
           "mu": [round(float(x), 2) for x in mean_action(agent, ranges)],
           "v": {f"{float(DISTANCES[i]):.2f}": round(float(v[i]), 1) for i in idx}}
    if replay:
        if ckpt.get("replay") is None:
            raise SystemExit(f"--replay: {ckpt['path']} holds no replay buffer (checkpoint.save_replay=false?)")
        out["replay"] = replay_check(agent.loss_module, ckpt["replay"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--ranges", type=float, default=1.8, help="every lidar beam's range at the probe states (m)")
    ap.add_argument("--replay", action="store_true", help="also check the critic on the stored transitions (last.pt)")
    ap.add_argument("--out", help="append each run's JSON line to this file")
    a = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{'run':<46} {'eval %':>6} {'front m':>7} {'drop':>6} {'mu(s)':>12}  " + " ".join(f"V({d:.2f})" for d in SHOWN))
    for run in a.runs:
        r = study(Path(run), a.ranges, a.replay)
        name = f"{str(run).split('runs/')[-1]}@{r['frames']}"  # the run's path below runs/
        ev = "-" if r["eval_success"] is None else f"{r['eval_success']:.0f}"
        mu = f"({r['mu'][0]:.2f}, {r['mu'][1]:.2f})"
        print(f"{name:<46} {ev:>6} {r['front_m']:>7.2f} {r['drop']:>6.1f} {mu:>12}  "
              + " ".join(f"{x:>7.1f}" for x in r["v"].values()))
        if "replay" in r:
            rp = r["replay"]
            print(f"  replay ({rp['rows']} rows): Q > {RETURN_MAX:.0f} on {100 * rp['q_above_max_frac']:.1f} %; mean Q by "
                  f"distance {rp['q_by_distance']}; {rp['goal_rows']} rows ending at a goal: Q median "
                  f"{rp.get('goal_rows_q_median', '-')} vs reward {rp.get('goal_rows_reward_mean', '-')}; "
                  f"{rp['near_rows']} rows within 0.5 m of the goal, {rp['near_rows_terminal']} of them terminal")
        print(json.dumps(r), flush=True)
        if a.out:
            with open(a.out, "a") as f:
                f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
