"""The report's figures (paper Fig. 4 and Fig. 5/6, the periodic-evaluation panel and the setups side by side over
training), drawn from what ``nav.report`` discovered: its training-run and evaluation dicts (see ``nav.report``'s
docstring for the layout).

Kept apart from ``nav.report`` so the tables read without the plotting code; matplotlib is imported only when a
figure is drawn (a report without figures needs no display backend).
"""

from __future__ import annotations

import math
import pathlib
import sys

import numpy as np

from nav.reporting.tables import (
    APPROACHES,
    EXTRA,
    LABELS,
    MAIN_SETUP,
    TABLE1_SCENARIOS,
    _approach_order,
    _dedup_runs,
    _is_table1,
    _periodic_of,
    _scenario_order,
    one_per_seed,
    periodic_evaluations,
)


def read_reward_curve(path):
    """(frames, moving-average episode reward) from a metrics.csv; tolerant of missing columns."""
    import pandas as pd

    try:
        df = pd.read_csv(path)
    except Exception as e:
        print(f"[nav.report] cannot read {path}: {e}", file=sys.stderr)
        return None
    if df.empty:
        return None
    if "episode_reward_ma" in df:
        y = df["episode_reward_ma"]
    else:
        col = next((c for c in ("episode_reward", "reward_ma", "eval_reward", "reward") if c in df), None)
        if col is None:
            return None
        y = df[col].rolling(10, min_periods=1).mean()
    x = df["frames"] if "frames" in df else pd.Series(np.arange(len(df)))
    ok = y.notna() & x.notna()
    return x[ok].to_numpy(float), y[ok].to_numpy(float)


def fig_training_reward(runs, path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = [s for s in (*TABLE1_SCENARIOS, EXTRA) if any(r["scenario"] == s for r in runs)]
    scenarios += sorted({r["scenario"] for r in runs} - set(scenarios))
    if not scenarios:
        return False
    fig, axes = plt.subplots(1, len(scenarios), figsize=(4.5 * len(scenarios), 3.6), squeeze=False)
    for ax, scen in zip(axes[0], scenarios, strict=True):
        for k, a in enumerate([*APPROACHES, *sorted({r["approach"] for r in runs} - set(APPROACHES))]):
            curves = [read_reward_curve(r["metrics_path"]) for r in runs if r["scenario"] == scen and r["approach"] == a]
            curves = [c for c in curves if c is not None and len(c[0])]
            if not curves:
                continue
            hi = min(c[0].max() for c in curves)
            lo = max(c[0].min() for c in curves)
            grid = np.linspace(lo, hi, 200) if hi > lo else np.array([lo])
            ys = np.stack([np.interp(grid, *c) for c in curves])
            color = f"C{k % 10}"
            ax.plot(grid, ys.mean(0), color=color, label=f"{LABELS.get(a, a)} ({len(curves)})")
            if len(curves) > 1:
                ax.fill_between(grid, ys.min(0), ys.max(0), color=color, alpha=0.15)
        ax.set_title(f"{scen.upper()}: moving-average training reward")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("episode reward (MA)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def fig_periodic(runs, evals, path) -> bool:
    """Each run's periodic evaluation success against frames (one line per seed) with its final 100-trial
    evaluation as a star at the end, one panel per (training scenario, approach): the snapshot-to-snapshot spread
    that ``periodic.md`` summarises, and how much one final number can sit above or below it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    final = {(s["approach"], s["scenario"], s["seed"]): s["success"] for s in evals if _is_table1(s)}
    curves: dict[tuple, list] = {}
    for r in _dedup_runs(runs):
        got = _periodic_of(r)
        if got is None:
            continue
        ev, end = got
        curves.setdefault((r["scenario"], r["approach"]), []).append(
            (r["seed"], ev, end, final.get((r["approach"], r["scenario"], r["seed"]))))
    if not curves:
        return False
    scenarios = sorted({k[0] for k in curves}, key=_scenario_order)
    approaches = sorted({k[1] for k in curves}, key=_approach_order)
    # at least 6 x 2.6 in: the title fits (one run alone made a 230 x 200 px figure that cut it off)
    fig, axes = plt.subplots(len(scenarios), len(approaches), figsize=(max(6.0, 2.3 * len(approaches)),
                                                                        max(2.6, 2.0 * len(scenarios))),
                             squeeze=False, sharey=True)
    for i, scen in enumerate(scenarios):
        for j, a in enumerate(approaches):
            ax = axes[i][j]
            for seed, ev, end, fin in sorted(curves.get((scen, a), []), key=lambda c: c[0]):
                color = f"C{seed % 10}"
                ax.plot(ev["eval_frames"] / 1000, ev["eval_success"], color=color, lw=1, label=f"seed {seed}")
                if fin is not None:
                    ax.plot([end / 1000], [fin], marker="*", ms=9, color=color, mec="k", mew=0.5, ls="none")
            ax.set_ylim(-5, 105)
            ax.grid(alpha=0.3)
            ax.set_title(f"{scen.upper()} {LABELS.get(a, a)}", fontsize=8)
            ax.tick_params(labelsize=7)
            if i == len(scenarios) - 1:
                ax.set_xlabel("frames (k)", fontsize=7)
            if j == 0:
                ax.set_ylabel("success %", fontsize=7)
            if curves.get((scen, a)):
                ax.legend(fontsize=5, loc="lower right")
    fig.suptitle("Periodic evaluations (lines, 20 trials each) and the final evaluation (stars, 100 trials)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def setups_curves(runs, evals) -> dict:
    """{(scenario, approach): [(setup, seed, updates, success, final)]} for every cell trained under more than one
    setup (configs/setup/): each run's periodic evaluations against the learner updates made by then, and its
    final evaluation (its setup's Table I cell, 100 trials; None without one).

    Updates, not frames: the setups differ in frames per update (`setup=authors`: ``utd_ratio`` 0.5, so 2 frames),
    and the paper's budget is a number of updates. They are read from the run's metrics.csv (``frames``,
    ``updates``) at each evaluation's frame count; a run without an ``updates`` column is left out."""
    import pandas as pd

    table1 = [s for s in evals if s["view"] == "main" and s["action"] != "sample" and s["setup"] is not None
              and _is_table1(s)]
    final = {(s["approach"], s["scenario"], s["seed"], setup): s  # one_per_seed's key has no setup: one at a time
             for setup in {s["setup"] for s in table1} for s in one_per_seed([s for s in table1 if s["setup"] == setup])}
    cells: dict[tuple, list] = {}
    for r in runs:
        try:
            m = pd.read_csv(r["metrics_path"])
        except Exception as e:
            print(f"[nav.report] cannot read {r['metrics_path']}: {e}", file=sys.stderr)
            continue
        if not {"frames", "updates"} <= set(m):
            continue
        ev = periodic_evaluations(r["metrics_path"], m).dropna()
        m = m[["frames", "updates"]].apply(pd.to_numeric, errors="coerce").dropna().sort_values("frames")
        if ev.empty or m.empty:
            continue
        updates = np.interp(ev["eval_frames"].to_numpy(float), m["frames"].to_numpy(float), m["updates"].to_numpy(float))
        fin = final.get((r["approach"], r["scenario"], r["seed"], r["setup"]))
        cells.setdefault((r["scenario"], r["approach"]), []).append(
            (r["setup"], r["seed"], updates, ev["eval_success"].to_numpy(float),
             None if fin is None else (float(m["updates"].iloc[-1]), float(fin["success"]))))
    return {k: sorted(v, key=lambda c: (c[0] != MAIN_SETUP, c[0], c[1])) for k, v in cells.items()
            if len({c[0] for c in v}) > 1}


def fig_setups(runs, evals, path) -> bool:
    """The setups side by side over training: one panel per cell trained under more than one setup, a line per
    run coloured by its setup, its final evaluation as a star at its last update (``setups_curves``)."""
    cells = setups_curves(runs, evals)
    if not cells:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted(cells, key=lambda k: (_scenario_order(k[0]), _approach_order(k[1])))
    setups = sorted({c[0] for v in cells.values() for c in v}, key=lambda x: (x != MAIN_SETUP, x))
    color = {s: f"C{i % 10}" for i, s in enumerate(setups)}
    ncol = min(len(keys), 4)
    nrow = math.ceil(len(keys) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(max(6.0, 3.0 * ncol), 2.5 * nrow + 0.5), squeeze=False, sharey=True)
    for ax in axes.flat[len(keys):]:
        ax.axis("off")
    for ax, key in zip(axes.flat, keys, strict=False):
        for setup, _seed, upd, succ, fin in cells[key]:
            ax.plot(upd / 1000, succ, color=color[setup], lw=0.9, alpha=0.8)
            if fin is not None:
                ax.plot([fin[0] / 1000], [fin[1]], marker="*", ms=8, color=color[setup], mec="k", mew=0.5, ls="none")
        n = {s: sum(c[0] == s for c in cells[key]) for s in setups}
        ax.set_title(f"{key[0].upper()} {LABELS.get(key[1], key[1])}: "
                     + ", ".join(f"{s} {n[s]}" for s in setups if n[s]), fontsize=8)
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("learner updates (k)", fontsize=7)
        ax.set_ylabel("success %", fontsize=7)
    handles = [plt.Line2D([], [], color=color[s], label=f"setup={s}") for s in setups]
    fig.legend(handles=handles, loc="lower center", ncol=len(setups), fontsize=8, frameon=False)
    fig.suptitle("The setups over training: periodic evaluations (lines, one per seed, 20 trials each) and the final "
                 "evaluation (stars, 100 trials)", fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def _load_traj(s: dict):
    p = pathlib.Path(s["_dir"]) / "trajectories.npz"
    if not p.is_file():
        return None
    with np.load(p, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def fig_trajectories(evals, scenario, path) -> bool:
    """Paper Fig. 5/6: the evaluation paths per approach over the arena (lowest seed of each approach)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nav.evaluation import viz

    cells = []
    for a in [*APPROACHES, *sorted({s["approach"] for s in evals} - set(APPROACHES))]:
        cand = sorted((s for s in evals if s["scenario"] == scenario and s["approach"] == a), key=lambda s: s["seed"])
        for s in cand:
            tr = _load_traj(s)
            if tr is not None:
                cells.append((a, s, tr))
                break
    if not cells:
        return False
    ncol = min(len(cells), 5)
    nrow = math.ceil(len(cells) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(max(3.6 * ncol, 7.0), 3.6 * nrow + 0.4), squeeze=False)
    for ax in axes.flat[len(cells):]:
        ax.axis("off")
    for ax, (a, s, tr) in zip(axes.flat, cells, strict=False):
        arena = {k: tr[k] for k in ("obstacle_kind", "obstacle_name", "obstacle_xyyaw", "obstacle_size") if k in tr}
        if "obstacle_kind" in arena:
            viz.draw_arena(ax, arena, targets=tr.get("targets"), start_pose=tr.get("start_pose"))
        viz.draw_trials(ax, tr["poses"][..., :2], tr["outcome"])
        ax.set_title(f"{LABELS.get(a, a)} seed {s['seed']}: {s['success']:.0f}% goal", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{scenario.upper()}: evaluation trajectories (green goal, red collision, orange timeout)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True
