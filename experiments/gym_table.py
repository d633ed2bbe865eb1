"""The results table of ``experiments.gym_baseline`` runs: one row per task and learner, seeds side by side.

    python -m experiments.gym_table outputs/gym_baseline_pendulum.jsonl            # markdown on stdout
    python -m experiments.gym_table runs.jsonl --out experiments/results/gym_baseline/pendulum.md

Input: the JSON lines that ``gym_baseline`` prints last (any number of files; a later line for the same task,
learner, replay and seed replaces an earlier one, so a rerun is simply appended). Per row: each seed's
``final_return``, the mean and the sample standard deviation over seeds, the rl-baselines3-zoo reference of the
learner's family (``reference`` in the line) and whether the mean reaches the task's goal: ``--goal`` when given,
else the reference's ``solved`` return (InvertedPendulum-v5: 950, Gymnasium's reward threshold), else
:data:`GOALS` (Pendulum-v1: -250, the band the learners are held to in docs/gym_baseline.md).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

ORDER = ("sac", "pdsrl", "ddpg", "pddrl")
#: the mean return a learner is held to, for tasks whose reference has no ``solved`` return
GOALS = {"Pendulum-v1": -250.0}


def read_runs(paths) -> dict[tuple, dict]:
    """(task, agent, prioritized, seed) -> the last JSON line of that run across ``paths``."""
    runs: dict[tuple, dict] = {}
    for path in paths:
        for n, line in enumerate(Path(path).read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                r = json.loads(line)
                runs[(r["task"], r["agent"], bool(r.get("prioritized")), int(r["seed"]))] = r
            except (json.JSONDecodeError, KeyError, TypeError) as e:
                raise ValueError(f"{path}:{n}: not a gym_baseline result line ({e})") from None
    return runs


def rows(runs: dict[tuple, dict]) -> list[dict]:
    groups: dict[tuple, dict[int, dict]] = {}
    for (task, agent, prio, seed), r in runs.items():
        groups.setdefault((task, agent, prio), {})[seed] = r
    rank = {a: i for i, a in enumerate(ORDER)}
    out = []
    for (task, agent, prio), by_seed in sorted(groups.items(),
                                               key=lambda kv: (kv[0][0], rank.get(kv[0][1].removesuffix("_p"), 9),
                                                               kv[0][1], kv[0][2])):
        finals = [by_seed[k]["final_return"] for k in sorted(by_seed)]
        ref = next((r.get("reference") for r in by_seed.values() if r.get("reference")), None)
        out.append({"task": task, "agent": agent + ("" if not prio or agent.endswith("_p") else "_p"),
                    "seeds": sorted(by_seed), "finals": finals, "mean": statistics.fmean(finals),
                    "std": statistics.stdev(finals) if len(finals) > 1 else float("nan"),
                    "frames": sorted({int(r["frames"]) for r in by_seed.values()}),
                    "updates_per_s": statistics.fmean(float(r.get("updates_per_s", float("nan")))
                                                      for r in by_seed.values()),
                    "reference": ref})
    return out


def _ref(ref) -> str:
    if not ref:
        return "—"
    if "algo" in ref:
        return f"{ref['algo'].upper()} {ref['mean']:.0f} +- {ref['std']:.0f} ({ref['steps'] // 1000}k)"
    return ", ".join(f"{k} {v:g}" for k, v in ref.items())


def goal_of(row: dict, goal: float | None = None) -> float | None:
    """``goal`` if given, else the reference's ``solved`` return, else the task's entry in :data:`GOALS`."""
    if goal is not None:
        return goal
    ref = row.get("reference") or {}
    return float(ref["solved"]) if "solved" in ref else GOALS.get(row["task"])


def table_md(table: list[dict], goal: float | None = None) -> str:
    lines = ["| task | learner | frames | final return per seed | mean | std over seeds | updates/s | "
             "reference (same family) | mean reaches the goal |",
             "|---|---|---:|---|---:|---:|---:|---|---|"]
    for r in table:
        g = goal_of(r, goal)
        per = " / ".join(f"{x:.0f}" for x in r["finals"])
        cells = [r["task"], r["agent"], "/".join(str(f) for f in r["frames"]),
                 f"{per} (seeds {', '.join(map(str, r['seeds']))})", f"{r['mean']:.1f}",
                 "—" if r["std"] != r["std"] else f"{r['std']:.1f}", f"{r['updates_per_s']:.1f}", _ref(r["reference"]),
                 "—" if g is None else f"{'yes' if r['mean'] >= g else 'no'} (>= {g:g})"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.gym_table", description=__doc__.split("\n")[0])
    ap.add_argument("jsonl", nargs="+", help="files of gym_baseline result lines")
    ap.add_argument("--goal", type=float, default=None,
                    help="the mean return a learner is held to (default: the reference's solved return, else "
                         "GOALS: Pendulum-v1 -250)")
    ap.add_argument("--out", default=None, help="also write the table here")
    args = ap.parse_args(argv)
    missing = [p for p in args.jsonl if not Path(p).is_file()]
    if missing:
        print(f"gym_table: error: no such file {missing[0]!r}", file=sys.stderr)
        return 2
    try:
        md = table_md(rows(read_runs(args.jsonl)), args.goal)
    except ValueError as e:
        print(f"gym_table: error: {e}", file=sys.stderr)
        return 2
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(md)
    print(md, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
