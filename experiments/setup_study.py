"""Which of the authors' differences produce the paper's S1 row? A one-factor-back study from ``setup=authors``.

    python -m experiments.setup_study run --factors c a h --jobs 2 --budget-hours 2.5   # resumable, as nav.paper
    python -m experiments.setup_study run --dry-run                                     # the plan
    python -m experiments.setup_study table                                             # the factor table (+ PNG)

``run --train-arg KEY=VALUE`` (repeatable) adds a Hydra override to every run after the cell's own, e.g.
``optim.precision=fp32`` on a CPU where ``auto`` would pick bf16 and the runs beside it are fp32.

The full setup is ``setup=authors`` (configs/setup/authors.yaml; its S1 runs are those of
``nav.paper --train-arg setup=authors --results results/authors``). Each factor group switches its keys back to the
``paper`` setup's values and nothing else, for DDPG, SAC and PDSRL-P on S1, seeds 0-2:

- a: goal / collision radii 0.25 / 0.12 and body collisions (authors: 0.35 / 0.18, lidar only);
- b: after a goal, a new goal from where the robot stands, and training goals kept clear of walls and the start
  (authors: back to the spawn pose; uniform goals, nothing rejected);
- b1: b's first half alone: a new goal from where the robot stands, training goals still uniform;
- c: the affine action map onto the paper's ranges (authors: tanh output in m/s and rad/s, clipped);
- d: the paper's returns (1-step DDPG / SAC, 5-step PDSRL) bootstrapped with gamma^k (authors: 5-step everywhere,
  gamma in DDPG and DSAC);
- d5: the bootstrap alone: 5-step returns kept, discounted by gamma^5 (the authors' gamma bug fixed). A no-op for
  SAC and PDDRL, whose authors' code used gamma^5 already, so run it for DDPG and PDSRL-P;
- e: final-layer U(+-3e-3) init and the default SAC-family actor init (authors: torch default; std 1 at the start);
- h: 1 000 random warm-up frames and utd_ratio 1 (authors: none, 0.5; both at the paper's 30 000 updates on S1).
- fixed: not one factor but the authors' two bugs fixed together, every other difference kept: d5 and the paper's
  goal rejection (training goals 0.3 m clear of walls and outside the goal radius of the start). Run it for all
  eight approaches: it is the bug-free candidate for the default.
- fixed_a: ``fixed`` with a's keys too, the paper's radii and body collisions, evaluated with them: whether the
  bug-free setup learns the task the paper describes, not only the one its code ran.
- fixed_b: ``fixed`` with the paper's episode rules (b: after a goal, a new goal from where the robot stands):
  whether the stay after a goal fails without the gamma bug too.

i (the target actor against the online one) is the second final evaluation every ``setup=authors`` run makes.

Each factor's runs go to ``runs/setup_study/<factor>/`` and are exported to
``experiments/results/setup_study/runs/<factor>/`` by ``nav.paper`` itself (resume, budget, grace, stash, export:
its own machinery; not below ``results/``, which ``nav.report`` reads as the setups' own runs). ``table`` reads the exported
summaries and writes ``experiments/results/setup_study/{table.md,cells.csv,fig_factors.png}``:
factor x approach -> seeds that learn (final success >= ``LEARNED_AT``) out of those run, mean final success, and a
two-sided Fisher exact p against the full setup's, twice: of the pooled trial successes (100 per seed; the trials of
one seed are not independent, since a seed's policy either has learned or not, so this p is far too small) and of
the seeds that learned (the honest one: with 3 seeds against 3 it cannot go below 0.1). Mechanism columns per
cell: training goals per 1 000 frames (``metrics.csv``: the finished episodes of each log interval times the
moving success rate at its end, an approximation), and the mean ``actor_saturation`` and critic estimate ``q_mean``
over the last quarter of training. ``table`` also shows a cell of an approach outside the three when one was run
(``--approaches ddpg_p``), and writes the S1 row of all eight approaches under ``setup=authors
agent.bootstrap=gamma_n``: the d5 cells where d5 changes an approach, the full setup's runs where it does not;
and the S1 row with both bugs fixed: the ``fixed`` cells of all eight.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

from nav.reporting.tables import APPROACHES as TABLE_I_APPROACHES

APPROACHES = ("ddpg", "sac", "pdsrl_p")
TABLE_ORDER = tuple(a for a in TABLE_I_APPROACHES if a != "bba")  # the learned approaches, in Table I's order
SEEDS = (0, 1, 2)
LEARNED_AT = 90.0  # a seed "learns" S1 when its final evaluation reaches this success %
#: factor -> (what it switches back, the paper-value overrides; "{n_steps}" = the approach's paper n_steps)
FACTORS: dict[str, tuple[str, tuple[str, ...]]] = {
    "a": ("radii 0.25 / 0.12, body collisions",
          ("env.goal_radius=0.25", "env.collision_range=0.12", "env.body_collision=true")),
    "b": ("goal: stay and new goal; goals rejected near walls / start",
          ("env.after_goal=stay", "env.goal_rejection=true")),
    "b1": ("goal: stay and new goal (half of b; goals still uniform)", ("env.after_goal=stay",)),
    "c": ("affine action map (paper ranges)",
          ("env.action_map=affine", "env.v_range=[-0.12,0.15]", "env.w_max=1.0")),
    "d": ("paper returns: n-step as configured, gamma^k", ("agent.n_steps={n_steps}", "agent.bootstrap=gamma_n")),
    "d5": ("5-step returns kept, bootstrapped with gamma^5 (the gamma bug fixed)", ("agent.bootstrap=gamma_n",)),
    "e": ("final-layer init 3e-3, default actor init", ("agent.final_layer_init=0.003", "agent.actor_init=default")),
    "h": ("1 000 random warm-up frames, utd_ratio 1", ("collector.init_random_frames=1000", "optim.utd_ratio=1.0")),
}
FACTORS["fixed"] = ("both bugs fixed: gamma^5 bootstrap (d5), goals rejected near walls / start (half of b)",
                    (*FACTORS["d5"][1], "env.goal_rejection=true"))
FACTORS["fixed_a"] = ("both bugs fixed, with the paper's radii 0.25 / 0.12 and body collisions (fixed + a)",
                      (*FACTORS["fixed"][1], *FACTORS["a"][1]))
FACTORS["fixed_b"] = ("both bugs fixed, with the paper's episode rules: stay and new goal after a goal (fixed + b)",
                      (*FACTORS["fixed"][1], *FACTORS["b1"][1]))
#: factor -> algorithms whose setup=authors value equals the paper value already (the cell would repeat the full row)
NO_OP: dict[str, frozenset[str]] = {"d5": frozenset({"sac", "pddrl"}), "d": frozenset({"pddrl"})}
#: factor -> (the factor whose cell it equals, for these algorithms): PDSRL's paper returns are 5-step with gamma^5
SAME_AS: dict[str, tuple[str, frozenset[str]]] = {"d": ("d5", frozenset({"pdsrl"}))}
#: factor -> the heading of its S1 row of all eight approaches (``fixed_row``) in table.md
EIGHT_ROWS = {"d5": "setup=authors with the gamma bug fixed (agent.bootstrap=gamma_n)",
              "fixed": "setup=authors_fixed (both bugs fixed: setup=authors agent.bootstrap=gamma_n "
                       "env.goal_rejection=true)",
              "fixed_a": "the paper's radii 0.25 / 0.12 and body collisions with both bugs fixed (setup=authors_fixed "
                         "env.goal_radius=0.25 env.collision_range=0.12 env.body_collision=true)"}
DEFAULT_ORDER = ("d5", "d", "c", "a", "h", "b", "b1", "e", "fixed", "fixed_a", "fixed_b")  # expected to matter most first
PAPER_N_STEPS = {"ddpg": 1, "sac": 1, "pddrl": 5, "pdsrl": 5}
FULL = "full"  # the row of the full setup=authors runs
STUDY_RESULTS = "experiments/results/setup_study/runs"  # the exported cells, one folder per factor


def is_no_op(factor: str, approach: str) -> bool:
    """Whether switching ``factor`` back leaves ``approach`` as in the full setup (``NO_OP``): nothing to run."""
    return approach.removesuffix("_p") in NO_OP.get(factor, ())


def same_as(factor: str, approach: str) -> str | None:
    """The factor whose cell ``factor``'s cell of ``approach`` repeats (``SAME_AS``), or None."""
    other, algos = SAME_AS.get(factor, (None, frozenset()))
    return other if approach.removesuffix("_p") in algos else None


def overrides(factor: str, approach: str) -> list[str]:
    """The Hydra overrides of one cell: ``setup=authors`` and the factor's paper values."""
    algo = approach.removesuffix("_p")
    return ["setup=authors", *(o.format(n_steps=PAPER_N_STEPS[algo]) for o in FACTORS[factor][1])]


def run(args) -> int:
    """Every factor through ``nav.paper.main``: one sweep per group of approaches with the same overrides (d's
    n_steps differs per approach), under one deadline for all of them."""
    import time

    from nav.sweep.paper import INTERRUPTED
    from nav.sweep.paper import main as paper_main

    deadline = time.time() + 3600 * args.budget_hours if args.budget_hours is not None else None
    rc = 0
    for factor in args.factors:
        groups: dict[tuple[str, ...], list[str]] = {}
        for approach in args.approaches:
            if is_no_op(factor, approach):
                print(f"[setup_study] factor {factor} leaves {approach} as in the full setup: skipped", flush=True)
                continue
            if other := same_as(factor, approach):
                print(f"[setup_study] factor {factor} of {approach} is its {other} cell: skipped", flush=True)
                continue
            groups.setdefault(tuple(overrides(factor, approach)), []).append(approach)
        for ovs, approaches in groups.items():
            argv = ["--approaches", *approaches, "--scenarios", "s1", "--seeds", *map(str, args.seeds),
                    "--out", str(Path(args.out) / factor), "--results", str(Path(args.results) / factor),
                    "--jobs", str(args.jobs), "--threads", str(args.threads), "--no-eval",
                    *(a for o in (*ovs, *args.train_arg) for a in ("--train-arg", o))]
            if deadline is not None:
                left_h = (deadline - time.time()) / 3600
                if left_h <= 0:
                    print("[setup_study] budget spent: run it again to continue", flush=True)
                    return rc
                argv += ["--budget-hours", f"{left_h:.4f}", "--grace-minutes", str(args.grace_minutes)]
            if args.stash:
                argv += ["--stash", str(Path(args.stash) / factor)]
            if args.dry_run:
                argv.append("--dry-run")
            print(f"[setup_study] factor {factor} ({FACTORS[factor][0]}): {' '.join(approaches)}", flush=True)
            r = paper_main(argv)
            if r == INTERRUPTED:  # Ctrl-C or SIGTERM: the runs in flight checkpointed; start no other factor
                print("[setup_study] interrupted: run it again to continue", flush=True)
                return r
            rc |= r
    return rc


# ---------------------------------------------------------------------------------------------- the table
def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided Fisher exact p of the 2x2 table [[a, b], [c, d]]: the total probability of every table with the
    same margins that is no more likely than the observed one (hypergeometric; Agresti 2002, §3.5.1)."""
    n1, n2, k = a + b, c + d, a + c

    def p(x: int) -> float:
        return math.comb(n1, x) * math.comb(n2, k - x) / math.comb(n1 + n2, k)

    p_obs = p(a)
    lo, hi = max(0, k - n2), min(k, n1)
    return min(1.0, sum(q for x in range(lo, hi + 1) if (q := p(x)) <= p_obs * (1 + 1e-9)))


def run_stats(run_dir: Path) -> dict | None:
    """Final success, trials and the mechanism columns of one exported run; None if it has not finished."""
    summary = run_dir / "summary.json"
    if not summary.is_file():
        return None
    s = json.loads(summary.read_text())
    trials = _trials(run_dir)
    goals_per_k, sat, q_late = _training_mechanism(run_dir / "metrics.csv")
    return {"success": float(s["final_eval"]["success"]), "trials": trials,
            "online": (s.get("final_eval_online") or {}).get("success"), "frames": int(s["frames"]),
            "goals_per_1k": goals_per_k, "saturation": sat, "q_late": q_late}


def _trials(run_dir: Path) -> int:
    t = run_dir / "eval_final" / "summary.json"
    return int(json.loads(t.read_text()).get("trials", 100)) if t.is_file() else 100


def _training_mechanism(metrics: Path) -> tuple[float, float, float]:
    """(training goals per 1 000 frames, mean actor saturation and mean critic estimate ``q_mean`` over the last
    quarter of the log). The returns lie in [-20, 200] (a goal's +200 ends the episode), so a late Q above 200
    is an overestimate and one close to 200 a flat value front."""
    nan = float("nan")
    if not metrics.is_file():
        return nan, nan, nan
    rows = list(csv.DictReader(metrics.open()))
    goals, prev_ep, frames = 0.0, 0, 0
    for r in rows:
        ep = int(float(r.get("episodes") or 0))
        if r.get("episode_success_ma"):
            goals += (ep - prev_ep) * float(r["episode_success_ma"])
        prev_ep, frames = ep, int(float(r["frames"]))
    late = rows[len(rows) * 3 // 4:]
    return (1000.0 * goals / frames if frames else nan,
            _mean(float(r["actor_saturation"]) for r in late if r.get("actor_saturation")),
            _mean(float(r["q_mean"]) for r in late if r.get("q_mean")))


def study_approaches(study: Path) -> tuple[str, ...]:
    """``APPROACHES`` and, after them in Table I's order, any other approach that has a cell under ``study``."""
    found = {d.name for d in study.glob("*/train/*") if d.is_dir()}
    return (*APPROACHES, *(a for a in TABLE_ORDER if a in found and a not in APPROACHES))


def cell_runs(root: Path, approach: str, seeds=SEEDS) -> dict[int, dict]:
    """seed -> ``run_stats`` of the finished S1 runs of ``approach`` below ``root`` (a results tree)."""
    return {k: st for k in seeds if (st := run_stats(root / "train" / approach / "s1" / f"seed{k}"))}


def cells(full: Path, study: Path, approaches=APPROACHES, seeds=SEEDS) -> list[dict]:
    """One row per (factor, approach), the full setup first."""
    out = []
    for factor in (FULL, *FACTORS):
        root = full if factor == FULL else study / factor
        for approach in approaches:
            out.append({"factor": factor, "approach": approach, "runs": cell_runs(root, approach, seeds)})
    base = {c["approach"]: c for c in out if c["factor"] == FULL}
    for c in out:
        c.update(_summarise(c["runs"], base[c["approach"]]["runs"] if c["factor"] != FULL else None))
    return out


def fixed_row(full: Path, study: Path, seeds=SEEDS, factor: str = "d5") -> list[dict]:
    """S1 of all eight learned approaches under ``setup=authors`` with ``factor``'s overrides: ``d5`` (the gamma bug
    fixed) or ``fixed`` (both bugs fixed). The factor's cell where it changes the approach, the full setup=authors
    runs where it does not (``NO_OP``)."""
    out = []
    for approach in TABLE_ORDER:
        no_op = is_no_op(factor, approach)
        runs = cell_runs(full if no_op else study / factor, approach, seeds)
        out.append({"approach": approach, "source": "full setup" if no_op else factor, "runs": runs,
                    **_summarise(runs, None)})
    return out


def fixed_md(row: list[dict]) -> str:
    head = "| | " + " | ".join(c["approach"] for c in row) + " |"
    def per_seed(key: str) -> str:  # one cell per approach: each seed's value of ``key``, "–" where it has none
        return " | ".join(" / ".join("–" if r[key] is None else f"{r[key]:.0f}" for r in c["runs"].values())
                          or "not run" for c in row)

    mean = " | ".join(f"{c['mean']:.1f} ({c['learned']} of {c['n']})" if c["n"] else "—" for c in row)
    src = " | ".join(c["source"] for c in row)
    done = [c for c in row if c["n"] == len(SEEDS)]
    tally = (f"{sum(c['learned'] for c in done)} of {len(SEEDS) * len(done)} runs learn S1 in the "
             f"{len(done)} approaches with {len(SEEDS)} seeds")
    return "\n".join([head, "|" + "---|" * (len(row) + 1), f"| final success %, per seed | {per_seed('success')} |",
                      f"| online actor %, per seed | {per_seed('online')} |",
                      f"| mean % (seeds learned) | {mean} |", f"| runs from | {src} |", "", tally]) + "\n"


def _summarise(runs: dict, base: dict | None) -> dict:
    if not runs:
        return {"n": 0}
    succ = [r["success"] for r in runs.values()]
    wins = sum(round(r["success"] * r["trials"] / 100) for r in runs.values())
    trials = sum(r["trials"] for r in runs.values())
    res = {"n": len(runs), "learned": sum(s >= LEARNED_AT for s in succ), "mean": sum(succ) / len(succ),
           "per_seed": succ, "seeds": list(runs), "wins": wins, "trials": trials,
           "goals_per_1k": _mean(r["goals_per_1k"] for r in runs.values()),
           "saturation": _mean(r["saturation"] for r in runs.values()),
           "q_late": _mean(r.get("q_late") for r in runs.values()),
           "online": _mean(r["online"] for r in runs.values() if r["online"] is not None)}
    if base:
        bw = sum(round(r["success"] * r["trials"] / 100) for r in base.values())
        bt = sum(r["trials"] for r in base.values())
        res["p"] = fisher_exact(wins, trials - wins, bw, bt - bw)
        bl = sum(r["success"] >= LEARNED_AT for r in base.values())
        res["p_seeds"] = fisher_exact(res["learned"], len(runs) - res["learned"], bl, len(base) - bl)
        res["base_same_seeds"] = [base[k]["success"] if k in base else None for k in runs]
    return res


def _mean(xs) -> float:
    xs = [x for x in xs if x is not None and x == x]
    return sum(xs) / len(xs) if xs else float("nan")


def _fmt(x, spec=".1f") -> str:
    return "—" if x is None or x != x else format(x, spec)


def table_md(rows: list[dict]) -> str:
    lines = ["| factor switched back | approach | seeds learned | mean success % (per seed) | seeds run | "
             "full setup, same seeds | Fisher p vs full: trials | seeds | "
             "online actor % | training goals / 1k frames | late actor saturation | late mean Q (returns <= 200) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in rows:
        name = "none (full setup=authors)" if c["factor"] == FULL else f"{c['factor']}: {FACTORS[c['factor']][0]}"
        if not c["n"] and c["approach"] not in APPROACHES:
            continue  # an approach outside the study's three shows only the cells it has
        if not c["n"]:
            noop = is_no_op(c["factor"], c["approach"])
            other = same_as(c["factor"], c["approach"])
            what = ("the full setup's runs (the factor changes nothing here)" if noop
                    else f"the {other} cell's runs (the same settings)" if other else "not run")
            lines.append(f"| {name} | {c['approach']} | {what} | | | | | | | | | |")
            continue
        per = " / ".join(f"{s:.0f}" for s in c["per_seed"])
        same = " / ".join("–" if s is None else f"{s:.0f}" for s in c.get("base_same_seeds", []))
        lines.append(f"| {name} | {c['approach']} | {c['learned']} of {c['n']} | {c['mean']:.1f} ({per}) | "
                     f"{', '.join(map(str, c['seeds']))} | {same or '—'} | "
                     f"{_fmt(c.get('p'), '.2g')} | {_fmt(c.get('p_seeds'), '.2g')} | {_fmt(c['online'])} | {_fmt(c['goals_per_1k'], '.2f')} | "
                     f"{_fmt(c['saturation'], '.2f')} | {_fmt(c['q_late'], '.0f')} |")
    return "\n".join(lines) + "\n"


def table(args) -> int:
    full, study = Path(args.full), Path(args.results)
    rows = cells(full, study, approaches=study_approaches(study))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = table_md(rows)
    eight = "".join(f"\n## S1 under {title}, all approaches\n\n" + fixed_md(fixed_row(full, study, factor=f))
                    for f, title in EIGHT_ROWS.items())
    (out / "table.md").write_text(
        f"# One factor back from setup=authors on S1 (learned: final success >= {LEARNED_AT:.0f} %; p: two-sided "
        f"Fisher exact tests against the full setup's: of the pooled trial successes, which treats a seed's 100 trials as "
        f"independent and is far too small, and of the seeds that learned)\n\n" + md + eight)
    with (out / "cells.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["factor", "approach", "seed", "success", "online_success", "goals_per_1k", "saturation", "q_late"])
        for c in rows:
            for k, r in c["runs"].items():
                w.writerow([c["factor"], c["approach"], k, r["success"], r["online"], r["goals_per_1k"],
                            r["saturation"], r["q_late"]])
    _plot(rows, out / "fig_factors.png")
    print(md + eight, end="")
    return 0


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    factors = [f for f in (FULL, *FACTORS) if any(c["n"] for c in rows if c["factor"] == f)]
    fig, ax = plt.subplots(figsize=(max(5, 1.3 * len(factors) + 2), 3.6), dpi=120)
    width = 0.8 / len(APPROACHES)
    for j, approach in enumerate(APPROACHES):
        for i, f in enumerate(factors):
            c = next(c for c in rows if c["factor"] == f and c["approach"] == approach)
            if not c["n"]:
                continue
            x = i + (j - (len(APPROACHES) - 1) / 2) * width
            ax.bar(x, c["mean"], width, color=f"C{j}", label=approach if i == 0 else None, alpha=0.8)
            ax.scatter([x] * len(c["per_seed"]), c["per_seed"], color="k", s=8, zorder=3)
    names = {FULL: "full", "fixed": "both bugs fixed", "fixed_a": "fixed, paper radii"}
    ax.set_xticks(range(len(factors)), [names.get(f, f"{f} back") for f in factors])
    ax.set_ylabel("final success % (S1)")
    ax.set_ylim(0, 105)
    ax.set_title("setup=authors, one factor switched back to the paper setup")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.setup_study", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train the factor cells (resumable: run it again to continue)")
    r.add_argument("--factors", nargs="+", default=list(DEFAULT_ORDER), choices=list(FACTORS))
    r.add_argument("--approaches", nargs="+", default=list(APPROACHES))
    r.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    r.add_argument("--out", default="runs/setup_study")
    # not below results/: these runs change setup=authors' keys, and nav.report reads results/ as the setups' runs
    r.add_argument("--results", default=STUDY_RESULTS)
    r.add_argument("--jobs", type=int, default=2)
    r.add_argument("--threads", default="1")
    r.add_argument("--budget-hours", type=float, default=None)
    r.add_argument("--grace-minutes", type=float, default=12.0)
    r.add_argument("--stash", default=None, help="as nav.paper --stash, one folder per factor below it")
    r.add_argument("--train-arg", action="append", default=[],
                   help="an extra Hydra override for every run, after the cell's own (e.g. optim.precision=fp32)")
    r.add_argument("--dry-run", action="store_true")
    t = sub.add_parser("table", help="the factor table from the exported runs")
    t.add_argument("--full", default="results/authors", help="the full setup=authors results")
    t.add_argument("--results", default=STUDY_RESULTS)
    t.add_argument("--out", default="experiments/results/setup_study")
    args = ap.parse_args(argv)
    if args.cmd == "run":
        bad = [a for a in args.approaches if a.removesuffix("_p") not in PAPER_N_STEPS]
        if bad:
            print(f"setup_study: error: unknown approach {bad[0]!r}", file=sys.stderr)
            return 2
        return run(args)
    return table(args)


if __name__ == "__main__":
    sys.exit(main())
