"""Paper tables and figures from evaluation and training directories (docs/design.md §6; paper Table I, II, Fig. 4-6).

    python -m nav.report runs/paper                   # writes runs/paper/report/
    python -m nav.report sweepA sweepB --out report/  # several sweep dirs are merged

Directory layout read (everything is discovered recursively under the given dirs, any depth):

* **evaluations**: every ``summary.json`` written by ``nav.evaluate`` is one evaluation. Fields used:
  ``approach`` (bba ddpg sac ddpg_p sac_p pddrl pdsrl pddrl_p pdsrl_p; falls back to ``agent``), ``scenario``
  (the evaluation scenario), ``train_scenario`` (null for BBA; an MJCF path counts by its stem, as the
  evaluation names a user's arena), ``seed`` (the training seed), ``success`` /
  ``collision`` / ``timeout`` (%), ``mean_path_length``, ``mean_steps_to_goal``, ``run_dir`` (the training run,
  optional). Beside it: ``trials.csv`` (per-trial rows, used for paired comparisons) and ``trajectories.npz``
  (paths + arena obstacles, used for the trajectory figures). The same (approach, scenario, train_scenario,
  seed) found twice: the newest file wins.
* **training runs**: a ``metrics.csv`` (columns ``frames`` and ``episode_reward_ma``; missing columns are
  tolerated: ``episode_reward`` is smoothed instead, the row number replaces ``frames``) either in a
  summary's ``run_dir`` or in any directory that also holds ``.hydra/config.yaml`` (``agent.name``,
  ``scenario.name``, ``seed``).

* **crashed runs**: a ``crashed.json`` (``exit_code``, ``log_tail``; written by ``nav.paper``) names its run by the
  ``.hydra/config.yaml`` beside it or else by its path ``.../<approach>/<scenario>/seed<k>/crashed.json`` (the
  results export keeps only that file). It counts only while that (approach, scenario, seed) has no Table I
  evaluation (a run retried to completion leaves a stale ``crashed.json`` in an older export).

``nav.paper`` writes ``<sweep>/train/<approach>/<scenario>/seed<k>/`` and
``<sweep>/eval/<approach>/<scenario>/seed<k>/`` (``scenario`` = ``extra`` for the Table II runs of the S3
models), which is one instance of this layout.

Outputs (in ``--out``, default ``<first dir>/report``): ``table1.md`` / ``table1.csv`` (rows = S1-S4, then
every other scenario evaluated where it was trained or by the BBA, e.g. a user's own arena; columns = BBA +
the 8 learned approaches, success %: mean over seeds and, with several seeds, a 95% percentile bootstrap CI
from ``torchrl.collectors.bootstrap_estimate``, resampled from a fixed seed so that the same files give the same
tables; the paper's value beside ours; a cell with fewer evaluated seeds than the fullest cell shows ``(n=k)``, a
crashed run without evaluation adds ``+1 crashed``, a cell whose only runs crashed reads ``crashed``; the crashed
runs are listed with their exit code and last log line), ``table1_detail.csv`` (all metrics per cell, with
``n_crashed``), ``table2.md`` / ``table2.csv`` (extra scenario, models trained on S3: success and crash %),
``transfer.md`` / ``.csv`` (every other evaluation on a scenario the model was not trained on),
``sampled.md`` / ``.csv`` (SAC-family cells: the deterministic success beside that of sampled actions, from the
``summary.json`` files marked ``"action": "sample"``, which no other table reads),
``comparisons.md`` / ``.csv`` (``torchrl.collectors.paired_comparison`` of the
distributional vs scalar critics and prioritized vs uniform replay, paired by seed, or by trial with one
seed), ``learning_speed.md`` / ``.csv`` (per cell: frames and wall time until the periodic evaluation first
reached >= 95 % success, see ``first_reaching``; ``learning_speed_runs.csv`` per run), ``periodic.md`` /
``periodic.csv`` / ``periodic_runs.csv`` (per cell and seed: Table I's final success beside the mean of the
periodic evaluations of the last ``LATE_FRACTION`` of training and the best one, read from ``evals.csv`` or else
the deduplicated ``metrics.csv``), ``fig4_training_reward.png``, ``fig_periodic_success.png`` (every run's periodic
curve with its final evaluation) and ``fig5_trajectories_<scenario>.png`` (one per evaluated scenario).
"""

from __future__ import annotations

import functools
import json
import math
import pathlib
import re
import sys

import numpy as np

from nav.envs.knobs import setup_name

APPROACHES = ("bba", "ddpg", "sac", "ddpg_p", "sac_p", "pddrl", "pdsrl", "pddrl_p", "pdsrl_p")
LABELS = dict(zip(APPROACHES, ("BBA", "DDPG", "SAC", "DDPG-P", "SAC-P", "PDDRL", "PDSRL", "PDDRL-P", "PDSRL-P"), strict=True))
TABLE1_SCENARIOS = ("s1", "s2", "s3", "s4")
EXTRA = "extra"

#: Paper Table I, simulation success % (docs/design.md §6).
PAPER_TABLE1 = {
    "s1": dict.fromkeys(APPROACHES, 100.0),
    "s2": dict(zip(APPROACHES, (62, 100, 0, 85, 64, 100, 100, 100, 100), strict=True)),
    "s3": dict(zip(APPROACHES, (75, 74, 0, 75, 0, 100, 100, 70, 100), strict=True)),
    "s4": dict(zip(APPROACHES, (73, 81, 25, 92, 0, 83, 98, 76, 100), strict=True)),
}
#: Paper Table II, extra scenario, models trained on S3, 12 trials: (success %, crash %).
PAPER_TABLE2 = {"ddpg": (58.3, 41.6), "ddpg_p": (100.0, 0.0), "pddrl": (100.0, 0.0), "pdsrl": (75.0, 8.3), "pdsrl_p": (100.0, 0.0)}
#: Paired comparisons (first vs second): distributional vs scalar critic, prioritized vs uniform replay.
COMPARISONS = (
    ("pddrl", "ddpg"), ("pdsrl", "sac"), ("pddrl_p", "ddpg_p"), ("pdsrl_p", "sac_p"),
    ("ddpg_p", "ddpg"), ("sac_p", "sac"), ("pddrl_p", "pddrl"), ("pdsrl_p", "pdsrl"),
)
METRICS = ("success", "collision", "timeout", "mean_path_length", "mean_steps_to_goal")
#: success % of a periodic evaluation that counts as "learned" (learning_speed.md)
LEARNED_SUCCESS = 95.0
#: the bootstrap's generator seed: the same result files always give the same CIs
BOOTSTRAP_SEED = 0


# ------------------------------------------------------------------------------------------ discovery
def scenario_key(name) -> str | None:
    """A scenario label as the report compares them: lower case, an MJCF path by its stem (``nav.scenarios``
    names a user's arena ``/x/my_arena.xml`` "my_arena", while a training config keeps the path)."""
    if name in (None, "None", "null", ""):
        return None
    s = str(name)
    return pathlib.Path(s).stem.lower() if s.lower().endswith(".xml") else s.lower()


#: the directories of a run's final evaluation of its other actor (``eval.final_both_actors``): not Table I's
OTHER_ACTOR_DIRS = ("eval_final_online", "eval_final_target")
#: the final evaluation of the best periodic snapshot (``eval.final_best``): the paper's way, not Table I's
BEST_SNAPSHOT_DIR = "eval_final_best"
MAIN_SETUP = "paper"


@functools.cache
def run_setup(path: str) -> str:
    """``setup.name`` of the training run a file under ``path`` belongs to (configs/setup/): read from the nearest
    ``config.yaml`` or ``.hydra/config.yaml`` up to three levels above; ``paper`` where there is none (the BBA's
    evaluations, runs from before the setup group, which all trained with the paper setup)."""
    import yaml

    p = pathlib.Path(path)
    for d in (p, *list(p.parents)[:3]):
        for c in (d / "config.yaml", d / ".hydra" / "config.yaml"):
            if c.is_file():
                try:
                    cfg = yaml.safe_load(c.read_text()) or {}
                except (OSError, yaml.YAMLError) as e:
                    print(f"[nav.report] unreadable {c} ({e}): counted as setup {MAIN_SETUP}", file=sys.stderr)
                    return MAIN_SETUP
                return setup_name(cfg)
    return MAIN_SETUP


def main_setup(setups) -> str:
    """The setup the main tables (Table I, II, ...) report: the paper's where present, else the only / first one
    (None, the BBA's, is every setup's)."""
    setups = sorted(set(setups) - {None})
    return MAIN_SETUP if MAIN_SETUP in setups or not setups else setups[0]


def find_evaluations(dirs) -> list[dict]:
    """All summary.json under ``dirs`` as dicts (plus ``_dir``), one per (approach, scenario, train scenario, seed,
    trials): a re-run with as many trials replaces the older (newest wins), one with another count does not (Table II
    has the paper's 12 trials and 100 of the same policy side by side)."""
    found: dict[tuple, tuple[float, dict]] = {}
    for d in dirs:
        for p in sorted(pathlib.Path(d).rglob("summary.json")):
            try:
                s = json.loads(p.read_text())
            except (OSError, json.JSONDecodeError) as e:
                print(f"[nav.report] skipping unreadable {p}: {e}", file=sys.stderr)
                continue
            if not isinstance(s, dict) or "success" not in s or "scenario" not in s:
                if not (isinstance(s, dict) and "final_eval" in s):  # a training run's summary is no evaluation
                    print(f"[nav.report] skipping {p}: not an evaluation summary (no 'success' / 'scenario')",
                          file=sys.stderr)
                continue
            s["approach"] = str(s.get("approach") or s.get("agent") or "policy").lower()
            s["scenario"] = scenario_key(s["scenario"])
            s["train_scenario"] = scenario_key(s.get("train_scenario"))
            s["seed"] = int(s.get("seed") or 0)
            s["trials"] = int(s.get("trials") or 0)
            s["action"] = str(s.get("action") or "deterministic")  # "sample": nav.train's eval_final_sample/
            s["actor"] = str(s.get("actor") or "online")  # which actor (eval.actor); older runs: the online one
            # the BBA trains nothing: its evaluations belong to every setup (None), a learned policy's to its run's
            s["setup"] = (None if s["train_scenario"] is None and s["approach"] == "bba"
                          else str(s.get("setup") or run_setup(str(p.parent))))
            s["view"] = ("other_actor" if p.parent.name in OTHER_ACTOR_DIRS else
                         "best_snapshot" if p.parent.name == BEST_SNAPSHOT_DIR else "main")
            s["_dir"] = str(p.parent)
            key = (s["approach"], s["scenario"], s["train_scenario"], s["seed"], s["trials"], s["action"], s["setup"],
                   s["view"])
            mtime = p.stat().st_mtime
            if key in found and (old := _run_dir(found[key][1]["_dir"])) != (new := _run_dir(s["_dir"])):
                print(f"[nav.report] two runs give the same cell {key[:4]} (setup {s['setup']}): {old} and {new}; "
                      f"the newer counts. A study that changes a setup's keys belongs outside the tree the report reads",
                      file=sys.stderr)
            if key not in found or mtime >= found[key][0]:
                found[key] = (mtime, s)
    return [v[1] for v in found.values()]


def _run_dir(eval_dir: str) -> str:
    """The training run an evaluation dir belongs to (``<run>/eval_final*``), or the dir itself (nav.evaluate's)."""
    p = pathlib.Path(eval_dir)
    return str(p.parent if p.name.startswith("eval_final") else p)


def one_per_seed(evals: list[dict]) -> list[dict]:
    """One evaluation per (approach, scenario, train scenario, seed): the one with the most trials (a Table I cell is
    the run's final 100-trial evaluation, not a shorter extra look at the same policy)."""
    best: dict[tuple, dict] = {}
    for s in evals:
        key = (s["approach"], s["scenario"], s["train_scenario"], s["seed"])
        if key not in best or s["trials"] > best[key]["trials"]:
            best[key] = s
    return list(best.values())


def _is_table1(s: dict) -> bool:
    """A Table I cell: evaluated where it was trained (or the BBA), on any scenario but extra (Table II's)."""
    return s["scenario"] != EXTRA and s["train_scenario"] in (None, s["scenario"])


def _is_table2(s: dict) -> bool:
    return s["scenario"] == EXTRA and s["train_scenario"] in (None, "s3")


def _is_transfer(s: dict) -> bool:
    """Trained on one scenario, evaluated on another (Table II's S3 -> extra aside)."""
    return s["train_scenario"] not in (None, s["scenario"]) and not _is_table2(s)


def table1_scenarios(evals: list[dict]) -> list[str]:
    """Table I's rows: the paper's S1-S4, then every other scenario with a Table I evaluation (a user's arena)."""
    return [*TABLE1_SCENARIOS, *sorted({s["scenario"] for s in evals if _is_table1(s)} - set(TABLE1_SCENARIOS))]


def find_training_runs(dirs, evaluations=()) -> list[dict]:
    """Training runs with a metrics.csv: {approach, scenario, seed, metrics_path}, one per (approach, scenario, seed).

    The runs under ``dirs`` come first (what the report is given, e.g. the exported ``results/train``); an
    evaluation's ``run_dir`` adds a run only if no run of that identity was found there. Without this an exported
    run counted twice on the machine that still holds its original directory (Table II's evaluations point to it),
    and Fig. 4's legend said 2 seeds where there was one.
    """
    runs: dict[tuple, dict] = {}
    for d in dirs:
        for m in sorted(pathlib.Path(d).rglob("metrics.csv")):
            cfg_path = m.parent / ".hydra" / "config.yaml"
            if not cfg_path.is_file():
                continue
            try:
                import yaml

                cfg = yaml.safe_load(cfg_path.read_text()) or {}
                agent = cfg.get("agent") or {}
                scen = cfg.get("scenario") or {}
                run = {
                    "approach": str(agent.get("name")).lower(),
                    "scenario": scenario_key(scen.get("name") if isinstance(scen, dict) else scen),
                    "seed": int(cfg.get("seed") or 0),
                    "metrics_path": m,
                    "setup": setup_name(cfg),
                }
            except Exception as e:  # a foreign or broken config: skip it, say so
                print(f"[nav.report] skipping {m}: {e}", file=sys.stderr)
                continue
            key = (run["approach"], run["scenario"], run["seed"], run["setup"])
            if key in runs:
                print(f"[nav.report] {m.parent}: a second run of {'/'.join(map(str, key))}; Fig. 4 uses "
                      f"{runs[key]['metrics_path'].parent}", file=sys.stderr)
                continue
            runs[key] = run
    for s in evaluations:
        rd = s.get("run_dir")
        if rd and (pathlib.Path(rd) / "metrics.csv").is_file() and s.get("train_scenario"):
            key = (s["approach"], s["train_scenario"], s["seed"], s["setup"])
            runs.setdefault(key, {"approach": s["approach"], "scenario": s["train_scenario"], "seed": s["seed"],
                                  "metrics_path": pathlib.Path(rd) / "metrics.csv", "setup": s["setup"]})
    return list(runs.values())


def _run_identity(run_dir: pathlib.Path) -> tuple[str, str, int] | None:
    """(approach, scenario, seed) of a run dir: from its .hydra/config.yaml, else from the path
    ``<approach>/<scenario>/seed<k>`` (a crashed run is exported as its crashed.json alone)."""
    cfg_path = run_dir / ".hydra" / "config.yaml"
    if cfg_path.is_file():
        try:
            import yaml

            cfg = yaml.safe_load(cfg_path.read_text()) or {}
            scen = cfg.get("scenario") or {}
            return (str((cfg.get("agent") or {}).get("name")).lower(),
                    scenario_key(scen.get("name") if isinstance(scen, dict) else scen), int(cfg.get("seed") or 0))
        except Exception as e:  # fall back to the path
            print(f"[nav.report] unreadable {cfg_path} ({e}); naming the run by its path", file=sys.stderr)
    m = re.fullmatch(r"seed(\d+)", run_dir.name)
    if m is None or len(run_dir.parts) < 3:
        return None
    return run_dir.parent.parent.name.lower(), scenario_key(run_dir.parent.name), int(m.group(1))


def find_crashed(dirs) -> list[dict]:
    """Every crashed.json under ``dirs``: {approach, scenario, seed, exit_code, log_tail, _dir}; one per run
    (the newest file wins, as for evaluations)."""
    found: dict[tuple, tuple[float, dict]] = {}
    for d in dirs:
        for p in sorted(pathlib.Path(d).rglob("crashed.json")):
            ident = _run_identity(p.parent)
            if ident is None:
                print(f"[nav.report] skipping {p}: not under <approach>/<scenario>/seed<k>/", file=sys.stderr)
                continue
            try:
                c = json.loads(p.read_text())
            except (OSError, json.JSONDecodeError):
                c = {}  # a crash record that is itself broken still says the run crashed
            c = c if isinstance(c, dict) else {}
            rec = dict(zip(("approach", "scenario", "seed"), ident, strict=True), exit_code=c.get("exit_code"),
                       log_tail=str(c.get("log_tail") or ""), _dir=str(p.parent), setup=run_setup(str(p.parent)))
            ident = (*ident, rec["setup"])
            mtime = p.stat().st_mtime
            if ident not in found or mtime >= found[ident][0]:
                found[ident] = (mtime, rec)
    return [found[k][1] for k in sorted(found, key=str)]


def crashed_without_evaluation(crashed: list[dict], evals: list[dict]) -> list[dict]:
    """The crashed runs that have no Table I evaluation (a stale crashed.json of a run since finished is not)."""
    done = {(s["approach"], s["scenario"], s["seed"]) for s in evals if _is_table1(s)}
    return [c for c in crashed if (c["approach"], c["scenario"], c["seed"]) not in done]


# ------------------------------------------------------------------------------------------ statistics
def estimate(values, seed: int = BOOTSTRAP_SEED) -> dict:
    """Mean over seeds and a 95% percentile bootstrap CI (torchrl.collectors.bootstrap_estimate)."""
    import torch
    from torchrl.collectors import bootstrap_estimate

    v = [float(x) for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not v:
        return {"n": 0, "mean": None, "ci_low": None, "ci_high": None}
    r = bootstrap_estimate(
        torch.tensor(v, dtype=torch.float64), statistic="mean", confidence=0.95, num_resamples=2000,
        generator=torch.Generator().manual_seed(seed),
    )
    return {"n": len(v), "mean": float(r["estimate"]), "ci_low": float(r["ci_low"]), "ci_high": float(r["ci_high"])}


def cell_stats(evals: list[dict]) -> dict:
    out = {}
    for m in METRICS:
        e = estimate([s.get(m) for s in evals])
        out.update({f"{m}_{k}": v for k, v in e.items() if k != "n"})
        out.setdefault("n_seeds", e["n"])
    out["n_seeds"] = len(evals)
    out["seeds"] = sorted(s["seed"] for s in evals)
    return out


def _trial_success(s: dict):
    p = pathlib.Path(s["_dir"]) / "trials.csv"
    if not p.is_file():
        return None
    import pandas as pd

    t = pd.read_csv(p)
    return (t["outcome_code"].to_numpy() == 1).astype(float) * 100.0


def compare(evals: list[dict]) -> list[dict]:
    """Paired comparisons (COMPARISONS) per scenario with torchrl.collectors.paired_comparison."""
    import torch
    from torchrl.collectors import paired_comparison

    by = {}
    for s in evals:
        by.setdefault((s["approach"], s["scenario"], s["train_scenario"]), {})[s["seed"]] = s
    rows = []
    scen_keys = sorted({(s["scenario"], s["train_scenario"]) for s in evals}, key=str)
    for scen, train in scen_keys:
        for a, b in COMPARISONS:
            A, B = by.get((a, scen, train)), by.get((b, scen, train))
            if not A or not B:
                continue
            common = sorted(set(A) & set(B))
            if not common:
                continue
            if len(common) >= 2:
                unit = "seed"
                x = torch.tensor([A[k]["success"] for k in common], dtype=torch.float64)
                y = torch.tensor([B[k]["success"] for k in common], dtype=torch.float64)
            else:
                ta, tb = _trial_success(A[common[0]]), _trial_success(B[common[0]])
                if ta is None or tb is None or len(ta) != len(tb):
                    continue
                unit = "trial"
                x, y = torch.tensor(ta), torch.tensor(tb)
            r = paired_comparison(x, y, statistic="mean", num_resamples=2000, generator=torch.Generator().manual_seed(BOOTSTRAP_SEED))
            rows.append({
                "scenario": scen, "train_scenario": train, "first": a, "second": b, "unit": unit, "n": len(x),
                "diff_success": float(r["estimate"]), "ci_low": float(r["ci_low"]), "ci_high": float(r["ci_high"]),
                "p_improvement": float(r["probability_of_improvement"]),
            })
    return rows


# ------------------------------------------------------------------------------------------ tables
def _approach_order(a: str) -> tuple[int, str]:
    """Sort key: the paper's column order, then any other approach by name."""
    return (APPROACHES.index(a) if a in APPROACHES else len(APPROACHES), a)


def _scenario_order(scen: str) -> tuple[int, str]:
    """Sort key: S1-S4, extra, then any other scenario by name."""
    order = (*TABLE1_SCENARIOS, EXTRA)
    return (order.index(scen) if scen in order else len(order), scen)


def _cell_order(cell: tuple[str, str]) -> tuple:
    """Sort key of a (scenario, approach) cell: Table I's rows, then its columns."""
    return (_scenario_order(cell[0]), _approach_order(cell[1]))


def _missing(x) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def _fmt(mean, lo=None, hi=None, n=1, nd=1):
    if _missing(mean):
        return "–"
    s = f"{mean:.{nd}f}"
    if n > 1 and not _missing(lo):
        s += f" [{lo:.{nd}f}, {hi:.{nd}f}]"
    return s


def _paper(x):
    return "–" if _missing(x) else (f"{x:.0f}" if float(x).is_integer() else f"{x:.1f}")


def table1(evals: list[dict], crashed=()):
    """Rows per (scenario, approach) with stats and the crashed runs without evaluation; plus the wide success
    table. ``crashed``: from ``crashed_without_evaluation``."""
    import pandas as pd

    t1 = one_per_seed([s for s in evals if _is_table1(s)])
    scenarios = table1_scenarios(evals)
    scenarios += sorted({c["scenario"] for c in crashed} - set(scenarios))
    approaches = list(APPROACHES) + sorted({s["approach"] for s in [*t1, *crashed]} - set(APPROACHES))
    detail = []
    for scen in scenarios:
        for a in approaches:
            cell = [s for s in t1 if s["scenario"] == scen and s["approach"] == a]
            dead = sorted(c["seed"] for c in crashed if c["scenario"] == scen and c["approach"] == a)
            row = {"scenario": scen, "approach": a, "paper_success": PAPER_TABLE1.get(scen, {}).get(a)}
            row.update(cell_stats(cell))  # every column, also for an empty cell (then None / 0 seeds)
            row.update(n_crashed=len(dead), crashed_seeds=dead)
            detail.append(row)
    detail = pd.DataFrame(detail)
    wide = detail.pivot(index="scenario", columns="approach", values="success_mean").reindex(
        index=scenarios, columns=approaches
    ).astype(float)
    return detail, wide, approaches


def table1_cell(r, max_seeds: int) -> str:
    """One Table I cell: "mean [CI]", "(n=k)" when it has fewer seeds than the fullest cell, "+k crashed";
    "crashed" when every run of it crashed, "–" when it has no run; the paper's value in parentheses."""
    n = 0 if _missing(r.get("n_seeds")) else int(r.get("n_seeds"))
    dead = int(r.get("n_crashed") or 0)
    if n:
        ours = _fmt(r.get("success_mean"), r.get("success_ci_low"), r.get("success_ci_high"), n)
        ours += f" (n={n})" if n < max_seeds else ""
        ours += f" +{dead} crashed" if dead else ""
    else:
        ours = ("crashed" if dead == 1 else f"{dead} crashed") if dead else "–"
    return f"{ours} ({_paper(r.get('paper_success'))})"


def _last_line(text: str, width: int = 120) -> str:
    """The last non-empty line of a log tail, shortened, safe in a markdown table cell."""
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    line = lines[-1] if lines else ""
    line = line if len(line) <= width else line[: width - 1] + "…"
    return line.replace("|", "\\|")


def write_table1_md(path, detail, approaches, crashed=()):
    head = "| Scenario | " + " | ".join(LABELS.get(a, a) for a in approaches) + " |"
    max_seeds = int(detail["n_seeds"].max()) if len(detail) else 0
    lines = [
        "# Table I — success % (ours, mean [95% bootstrap CI] over seeds; paper value in parentheses)",
        "",
        f"(n=k): fewer evaluated seeds than the fullest cell ({max_seeds}); +k crashed: runs that crashed before "
        "their evaluation; –: no run.",
        "",
        head,
        "|" + "---|" * (len(approaches) + 1),
    ]
    for scen in detail["scenario"].unique():
        cells = [table1_cell(detail[(detail.scenario == scen) & (detail.approach == a)].iloc[0], max_seeds)
                 for a in approaches]
        lines.append(f"| {scen.upper()} | " + " | ".join(cells) + " |")
    lines += ["", "## All metrics (mean over seeds)", "",
              "| Scenario | Approach | seeds | crashed | success % | collision % | timeout % | path length (m) | "
              "steps to goal |",
              "|---|---|---|---|---|---|---|---|---|"]
    for _, r in detail.iterrows():
        n = 0 if _missing(r.get("n_seeds")) else int(r.n_seeds)
        if not n and not r.n_crashed:
            continue  # an empty cell
        lines.append(
            f"| {r.scenario.upper()} | {LABELS.get(r.approach, r.approach)} | {n} | {int(r.n_crashed)} | "
            f"{_fmt(r.success_mean, r.success_ci_low, r.success_ci_high, n)} | "
            f"{_fmt(r.collision_mean)} | {_fmt(r.timeout_mean)} | {_fmt(r.mean_path_length_mean, nd=2)} | "
            f"{_fmt(r.mean_steps_to_goal_mean)} |"
        )
    if crashed:
        lines += ["", "## Crashed runs (crashed.json, no evaluation)", "",
                  "| Scenario | Approach | seed | exit code | last log line |", "|---|---|---|---|---|"]
        for c in sorted(crashed, key=lambda c: (c["scenario"], _approach_order(c["approach"]), c["seed"])):
            lines.append(f"| {c['scenario'].upper()} | {LABELS.get(c['approach'], c['approach'])} | {c['seed']} | "
                         f"{c.get('exit_code')} | {_last_line(c.get('log_tail', ''))} |")
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def table2(evals: list[dict]):
    import pandas as pd

    t2 = [s for s in evals if _is_table2(s)]
    approaches = [a for a in APPROACHES if any(s["approach"] == a for s in t2)]
    approaches += sorted({s["approach"] for s in t2} - set(approaches))
    rows = []
    for a in approaches:
        # one row per trial count: the paper's 12 (3 per target) and the 100 of Table I's protocol
        for n in sorted({s["trials"] for s in t2 if s["approach"] == a}):
            cell = [s for s in t2 if s["approach"] == a and s["trials"] == n]
            paper = PAPER_TABLE2.get(a, (None, None))
            rows.append({"approach": a, "trials_per_seed": n, "paper_success": paper[0], "paper_crash": paper[1],
                         **cell_stats(cell)})
    return pd.DataFrame(rows)


def write_table2_md(path, df):
    lines = [
        "# Table II — extra scenario, models trained on S3 (ours: mean [95% CI] over seeds; paper in parentheses)",
        "",
        "| Approach | trials | success % | crash % |",
        "|---|---|---|---|",
    ]
    for _, r in df.iterrows():
        n = int(r.n_seeds)
        lines.append(
            f"| {LABELS.get(r.approach, r.approach)} | {r.trials_per_seed} x {n} | "
            f"{_fmt(r.success_mean, r.success_ci_low, r.success_ci_high, n)} ({_paper(r.paper_success)}) | "
            f"{_fmt(r.collision_mean, r.collision_ci_low, r.collision_ci_high, n)} ({_paper(r.paper_crash)}) |"
        )
    if df.empty:
        lines.append("| (no extra-scenario evaluations found) | | | |")
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def transfer_table(evals: list[dict]):
    """One row per (train scenario, evaluation scenario, approach) of the ``_is_transfer`` evaluations."""
    import pandas as pd

    t = one_per_seed([s for s in evals if _is_transfer(s)])
    keys = sorted({(s["train_scenario"], s["scenario"], s["approach"]) for s in t},
                  key=lambda k: (k[0], k[1], *_approach_order(k[2])))
    rows = []
    for train, scen, a in keys:
        cell = [s for s in t if (s["train_scenario"], s["scenario"], s["approach"]) == (train, scen, a)]
        rows.append({"train_scenario": train, "scenario": scen, "approach": a, "trials_per_seed": cell[0].get("trials"),
                     **cell_stats(cell)})
    return pd.DataFrame(rows)


def write_transfer_md(path, df):
    lines = [
        "# Transfer — evaluated on another scenario than trained on (mean [95% CI] over seeds; Table II aside)",
        "",
        "| Trained on | Evaluated on | Approach | trials | success % | collision % | timeout % |",
        "|---|---|---|---|---|---|---|",
    ]
    for _, r in df.iterrows():
        n = int(r.n_seeds)
        lines.append(
            f"| {r.train_scenario.upper()} | {r.scenario.upper()} | {LABELS.get(r.approach, r.approach)} | "
            f"{r.trials_per_seed} x {n} | {_fmt(r.success_mean, r.success_ci_low, r.success_ci_high, n)} | "
            f"{_fmt(r.collision_mean)} | {_fmt(r.timeout_mean)} |"
        )
    if df.empty:
        lines.append("| (no cross-scenario evaluations found) | | | | | | |")
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def write_comparisons(out, rows):
    import pandas as pd

    df = pd.DataFrame(rows)
    df.to_csv(out / "comparisons.csv", index=False)
    lines = ["# Paired comparisons of success % (torchrl.collectors.paired_comparison, 95% bootstrap CI)", "",
             "| Scenario | first − second | unit (n) | Δ success % | P(first > second) |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['scenario'].upper()} | {LABELS.get(r['first'], r['first'])} − {LABELS.get(r['second'], r['second'])} | "
            f"{r['unit']} ({r['n']}) | {r['diff_success']:+.1f} [{r['ci_low']:+.1f}, {r['ci_high']:+.1f}] | {r['p_improvement']:.2f} |"
        )
    (out / "comparisons.md").write_text("\n".join(lines) + "\n")


def sampled_table(evals: list[dict], sampled: list[dict]):
    """Per Table I cell of the SAC family: the final policy's deterministic success (Table I's) beside the success
    of its sampled actions (``eval_final_sample/``, ``nav.models.TanhSample``), over the seeds that have both, and
    their difference paired by seed. Why: tanh(loc) can park the robot just outside the goal while the samples
    reach it (PDSRL S2 seed 1: 32 vs 100 %), so a low Table I cell may be the evaluation action, not the policy."""
    import pandas as pd

    det = {(s["approach"], s["scenario"], s["seed"]): s for s in evals if _is_table1(s)}
    pairs: dict[tuple, list[tuple[dict, dict]]] = {}
    for s in one_per_seed([s for s in sampled if _is_table1(s)]):
        d = det.get((s["approach"], s["scenario"], s["seed"]))
        if d is not None:
            pairs.setdefault((s["scenario"], s["approach"]), []).append((d, s))
    rows = []
    for (scen, a), ps in sorted(pairs.items(), key=lambda kv: _cell_order(kv[0])):
        ps = sorted(ps, key=lambda p: p[0]["seed"])
        dm, sm = estimate([d["success"] for d, _ in ps]), estimate([s["success"] for _, s in ps])
        diff = estimate([s["success"] - d["success"] for d, s in ps])
        rows.append({"scenario": scen, "approach": a, "n_seeds": len(ps), "seeds": [d["seed"] for d, _ in ps],
                     **{f"deterministic_{k}": v for k, v in dm.items() if k != "n"},
                     **{f"sampled_{k}": v for k, v in sm.items() if k != "n"},
                     **{f"diff_{k}": v for k, v in diff.items() if k != "n"},
                     "per_seed": "; ".join(f"{d['seed']}: {d['success']:.0f} -> {s['success']:.0f}" for d, s in ps),
                     "n_after_training": sum(1 for _, s in ps if s.get("source"))})
    return pd.DataFrame(rows)


def write_sampled_md(path, df):
    lines = [
        "# Deterministic vs sampled actions — the final policy of each SAC-family run, Table I's protocol",
        "",
        "Table I evaluates tanh(loc), as the paper does; *sampled* runs the same 100 trials with the policy's own "
        "samples (a fixed draw stream). Mean [95% CI] over the seeds that have both; the difference is paired by seed.",
        "",
        "| Scenario | Approach | seeds | deterministic success % | sampled success % | sampled − deterministic | per seed |",
        "|---|---|---|---|---|---|---|",
    ]
    for _, r in df.iterrows():
        n = int(r.n_seeds)
        lines.append(
            f"| {r.scenario.upper()} | {LABELS.get(r.approach, r.approach)} | {n} | "
            f"{_fmt(r.deterministic_mean, r.deterministic_ci_low, r.deterministic_ci_high, n)} | "
            f"{_fmt(r.sampled_mean, r.sampled_ci_low, r.sampled_ci_high, n)} | "
            f"{r.diff_mean:+.1f} | {r.per_seed} |")
    if df.empty:
        lines.append("| (no sampled evaluations found: nav.train writes them for SAC and PDSRL) | | | | | | |")
    later = int(df.n_after_training.sum()) if not df.empty else 0
    if later:
        lines += ["", f"{later} of the {int(df.n_seeds.sum())} sampled evaluations were computed after training, by "
                  "`experiments/sac_eval_action.py` (the same computation; each summary.json names its `source`)."]
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------ learning speed
def training_clock(df):
    """(frames, seconds of training since the run first started) of the rows of a metrics.csv that have both.

    ``time_total`` counts from the start of the process that wrote the row, so a resumed run's clock restarts:
    a row whose ``time_total`` is below the previous row's starts a new segment, offset by the previous
    segment's last value. The result is a lower bound of the wall time: it leaves out each segment's startup,
    the time between its last logged row and its stop, and frames trained again after a crash (the resumed
    run drops the rows after its checkpoint); a segment shorter than one log interval may go unnoticed."""
    if "frames" not in df or "time_total" not in df:
        return None
    ok = df["frames"].notna() & df["time_total"].notna()
    f, t = df.loc[ok, "frames"].to_numpy(float), df.loc[ok, "time_total"].to_numpy(float)
    if not len(f):
        return None
    restart = np.r_[False, t[1:] < t[:-1]]
    offset = np.cumsum(np.where(restart, np.r_[0.0, t[:-1]], 0.0))
    return np.r_[0.0, f], np.r_[0.0, t + offset]


def periodic_evaluations(metrics_path, metrics=None):
    """The periodic evaluations of a training run, in order: a DataFrame (eval_frames, eval_success), one row each.

    From ``evals.csv`` beside ``metrics_path`` when there is one (every evaluation); runs from before it existed
    have only metrics.csv, whose rows repeat the latest evaluation (deduplicated here by its frames; one that
    finished between two log rows behind another is missing there). A row without ``eval_frames`` (older files)
    keeps its log row's ``frames``."""
    import pandas as pd

    evals = pathlib.Path(metrics_path).with_name("evals.csv")
    df = pd.read_csv(evals) if evals.is_file() else (metrics if metrics is not None else pd.read_csv(metrics_path))
    if "eval_success" not in df:
        return pd.DataFrame({"eval_frames": [], "eval_success": []})
    ok = pd.to_numeric(df["eval_success"], errors="coerce").notna()
    frames = df["eval_frames"] if "eval_frames" in df else pd.Series(np.nan, index=df.index)
    if "frames" in df:
        frames = frames.fillna(df["frames"])
    out = pd.DataFrame({"eval_frames": pd.to_numeric(frames[ok], errors="coerce"),
                        "eval_success": pd.to_numeric(df.loc[ok, "eval_success"])})
    keep = ~out["eval_frames"].duplicated() | out["eval_frames"].isna()
    return out[keep].reset_index(drop=True)


def first_reaching(path, threshold: float = LEARNED_SUCCESS) -> dict:
    """When the periodic evaluation of a training run first reached ``threshold`` % success.

    Returns {status, frames, time_s}: status ``reached`` (frames = ``eval_frames``, the frame count of the
    evaluated policy, else the row's ``frames``; time_s = ``training_clock`` at those frames, interpolated
    between logged rows, None without ``time_total``), ``never`` (periodic evaluations, none that good) or
    ``no_eval`` (no periodic evaluation logged: ``eval.every_frames=0``, a short or unreadable run).
    The evaluations are read from ``evals.csv`` beside it when there is one (every evaluation; runs before it
    existed have only metrics.csv, whose rows repeat the latest evaluation and can miss one)."""
    import pandas as pd

    none = {"status": "no_eval", "frames": None, "time_s": None}
    try:
        df = pd.read_csv(path)
        ev = periodic_evaluations(path, df)
    except Exception as e:
        print(f"[nav.report] cannot read {path}: {e}", file=sys.stderr)
        return none
    if ev.empty:
        return none
    hit = ev[ev["eval_success"] >= threshold]
    if hit.empty:
        return {"status": "never", "frames": None, "time_s": None}
    row = hit.iloc[0]
    at = None if _missing(row["eval_frames"]) else float(row["eval_frames"])
    clock = training_clock(df)
    time_s = float(np.interp(at, *clock)) if clock is not None and at is not None else None
    return {"status": "reached", "frames": at, "time_s": time_s}


def _dedup_runs(runs: list[dict]) -> list[dict]:
    """One training run per (approach, scenario, seed): the newest metrics.csv (a sweep dir and its export)."""
    best: dict[tuple, dict] = {}
    for r in runs:
        k = (r["approach"], r["scenario"], r["seed"])
        mtime = pathlib.Path(r["metrics_path"]).stat().st_mtime
        if k not in best or mtime >= pathlib.Path(best[k]["metrics_path"]).stat().st_mtime:
            best[k] = r
    return [best[k] for k in sorted(best, key=lambda k: (_scenario_order(k[1]), _approach_order(k[0]), k[2]))]


def _per_run_value(r: dict) -> str:
    return f"{r['frames']:.0f}" if r["status"] == "reached" else ("never" if r["status"] == "never" else "no eval")


def learning_speed(runs: list[dict]):
    """Per run (``first_reaching``) and per cell (approach x training scenario): the mean frames and wall time
    over the seeds that reached ``LEARNED_SUCCESS`` and how many did; "never" when none did ("no eval" when no
    run of the cell logged a periodic evaluation). Returns
    (runs DataFrame, cells DataFrame)."""
    import pandas as pd

    per_run = [{"scenario": r["scenario"], "approach": r["approach"], "seed": r["seed"],
                **first_reaching(r["metrics_path"])} for r in _dedup_runs(runs)]
    cells = []
    for scen, a in dict.fromkeys((r["scenario"], r["approach"]) for r in per_run):
        rs = [r for r in per_run if (r["scenario"], r["approach"]) == (scen, a)]
        ok = [r for r in rs if r["status"] == "reached"]
        frames = [r["frames"] for r in ok if r["frames"] is not None]
        times = [r["time_s"] for r in ok if r["time_s"] is not None]
        none = "never" if any(r["status"] == "never" for r in rs) else "no eval"
        cells.append({
            "scenario": scen, "approach": a, "n_runs": len(rs), "n_reached": len(ok),
            "n_evaluated": sum(r["status"] != "no_eval" for r in rs),
            "frames_to_95_mean": (float(np.mean(frames)) if frames else None) if ok else none,
            "time_to_95_s_mean": (float(np.mean(times)) if times else None) if ok else none,
            "per_seed": "; ".join(f"{r['seed']}: {_per_run_value(r)}" for r in rs),
        })
    runs_df = pd.DataFrame(per_run, columns=["scenario", "approach", "seed", "status", "frames", "time_s"])
    runs_df["frames_to_95"] = [_per_run_value(r) for r in per_run]
    return runs_df, pd.DataFrame(cells, columns=["scenario", "approach", "n_runs", "n_evaluated", "n_reached",
                                                 "frames_to_95_mean", "time_to_95_s_mean", "per_seed"])


def _fmt_count(x) -> str:
    return "–" if _missing(x) else f"{x:,.0f}"


def _fmt_duration(s) -> str:
    if _missing(s):
        return "–"
    return f"{s:.0f} s" if s < 120 else (f"{s / 60:.1f} min" if s < 7200 else f"{s / 3600:.2f} h")


def write_learning_speed_md(path, cells) -> None:
    lines = [
        f"# Learning speed — training until the periodic evaluation first reached >= {LEARNED_SUCCESS:.0f} % success",
        "",
        "Frames: the frame count of the first policy evaluated that good; wall time: training time to those "
        "frames, summed over a resumed run's segments (a lower bound, see nav.report.training_clock). Mean over "
        "the seeds that reached it; reached: seeds that did / seeds with periodic evaluations; never: none did.",
        "",
        "| Scenario | Approach | reached | frames (mean) | wall time (mean) | per seed (frames) |",
        "|---|---|---|---|---|---|",
    ]
    for _, r in cells.iterrows():
        never = r.n_reached == 0
        frames = ("never" if r.n_evaluated else "no eval") if never else _fmt_count(r.frames_to_95_mean)
        wall = ("never" if r.n_evaluated else "no eval") if never else _fmt_duration(r.time_to_95_s_mean)
        lines.append(f"| {r.scenario.upper()} | {LABELS.get(r.approach, r.approach)} | {r.n_reached}/{r.n_evaluated} "
                     f"| {frames} | {wall} | {r.per_seed} |")
    if cells.empty:
        lines.append("| (no training runs with a metrics.csv found) | | | | | |")
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------ final vs periodic
#: the periodic evaluations of the last quarter of a run's frames are its "late" ones (S2-S4: 150 000-200 000)
LATE_FRACTION = 0.25


def _periodic_of(run: dict):
    """(periodic evaluations, the run's last frame count) of a training run; None without any (or unreadable)."""
    import pandas as pd

    try:
        metrics = pd.read_csv(run["metrics_path"])
        ev = periodic_evaluations(run["metrics_path"], metrics).dropna()
    except Exception as e:
        print(f"[nav.report] cannot read {run['metrics_path']}: {e}", file=sys.stderr)
        return None
    if ev.empty:
        return None
    frames = pd.to_numeric(metrics["frames"], errors="coerce").max() if "frames" in metrics else np.nan
    return ev, max(float(ev["eval_frames"].max()), float(np.nan_to_num(frames)))


def periodic_table(runs: list[dict], evals: list[dict]):
    """Per Table I cell: the final policy's success (Table I's, one policy, 100 trials) beside the mean of the
    periodic evaluations in the last ``LATE_FRACTION`` of training (each 4 x eval.trials_per_target trials of the
    weights at its frame count) and the best periodic evaluation, over the seeds that have both.

    Why: Table I, as the paper, scores one policy per seed, and these runs move a lot between snapshots (PDSRL S2
    seed 1: 100 % at each of its last periodic evaluations, 32 % for final.pt 4 800 frames later). The late mean
    averages over the policies of the end of training, so it tells whether a cell's number is the run or the
    snapshot. The best periodic evaluation is selected on the same targets: an optimistic bound, not a result."""
    import pandas as pd

    final = {(s["approach"], s["scenario"], s["seed"]): s for s in evals if _is_table1(s)}
    cells: dict[tuple, list[dict]] = {}  # in _dedup_runs' order: by cell (_cell_order), then seed
    for r in _dedup_runs(runs):
        f = final.get((r["approach"], r["scenario"], r["seed"]))
        if f is None:
            continue
        got = _periodic_of(r)
        if got is None:
            continue
        ev, total = got
        late = ev[ev["eval_frames"] >= (1.0 - LATE_FRACTION) * total]
        best = ev.loc[ev["eval_success"].idxmax()]
        cells.setdefault((r["scenario"], r["approach"]), []).append({
            "scenario": r["scenario"], "approach": r["approach"],
            "seed": r["seed"], "final": float(f["success"]), "late": float(late["eval_success"].mean()),
            "n_late": len(late), "best": float(best["eval_success"]), "best_frames": int(best["eval_frames"])})
    rows = []
    for (scen, a), ps in cells.items():
        fm, lm = estimate([p["final"] for p in ps]), estimate([p["late"] for p in ps])
        rows.append({"scenario": scen, "approach": a, "n_seeds": len(ps), "seeds": [p["seed"] for p in ps],
                     **{f"final_{k}": v for k, v in fm.items() if k != "n"},
                     **{f"late_{k}": v for k, v in lm.items() if k != "n"},
                     "best_mean": float(np.mean([p["best"] for p in ps])),
                     "n_late_evals": int(sum(p["n_late"] for p in ps)),
                     "per_seed": "; ".join(f"{p['seed']}: {p['final']:.0f} / {p['late']:.0f} / {p['best']:.0f}"
                                           + (f"@{p['best_frames'] / 1000:.0f}k" if p["best"] > 0 else "")
                                           for p in ps)})
    per_run = [p for ps in cells.values() for p in ps]
    return (pd.DataFrame(per_run, columns=["scenario", "approach", "seed", "final", "late", "n_late", "best",
                                           "best_frames"]), pd.DataFrame(rows))


def periodic_summary(per_run) -> str:
    """One sentence over the runs where the final or the late periodic success is above 0 (a run at 0 in both
    says nothing about their agreement): their mean and mean absolute difference, correlation, and large gaps."""
    act = per_run[(per_run["final"] > 0) | (per_run["late"] > 0)]
    if len(act) < 2:
        return ""
    d = act["late"] - act["final"]
    corr = act[["late", "final"]].corr().iloc[0, 1]
    return (f"Over the {len(act)} of {len(per_run)} runs where either is above 0: late − final {d.mean():+.1f} "
            f"points on average (median {d.median():+.1f}), {d.abs().mean():.1f} in absolute value, correlation "
            f"{corr:.2f}; the final one above the late ones in {int((d < 0).sum())}; {int((d.abs() >= 25).sum())} "
            "of them differ by 25 points or more.")


def write_periodic_md(path, df, per_run=None) -> None:
    lines = [
        "# Final vs periodic evaluations — one policy per seed (Table I) against the end of training",
        "",
        f"*final*: Table I's number, the final policy on 100 trials. *late periodic*: the mean success of the periodic "
        f"evaluations in the last {LATE_FRACTION:.0%} of the run's frames (each a different snapshot of the weights, "
        "20 trials at the defaults). *best periodic*: the highest periodic evaluation, selected on the same targets "
        "(optimistic). Mean [95% CI] over the seeds that have both; per seed: final / late / best@frames.",
        "",
        "| Scenario | Approach | seeds | final success % | late periodic success % | late − final | best periodic % "
        "| per seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for _, r in df.iterrows():
        n = int(r.n_seeds)
        lines.append(
            f"| {r.scenario.upper()} | {LABELS.get(r.approach, r.approach)} | {n} | "
            f"{_fmt(r.final_mean, r.final_ci_low, r.final_ci_high, n)} | "
            f"{_fmt(r.late_mean, r.late_ci_low, r.late_ci_high, n)} | {r.late_mean - r.final_mean:+.1f} | "
            f"{r.best_mean:.1f} | {r.per_seed} |")
    if df.empty:
        lines.append("| (no training run with periodic evaluations and a final evaluation found) | | | | | | | |")
    if per_run is not None:
        scenarios = sorted(set(per_run["scenario"]), key=_scenario_order)
        long = [sc for sc in scenarios if sc != "s1"]  # S1 trains 30 000 frames, the others 200 000
        groups = [("all scenarios", per_run)]
        if "s1" in scenarios and len(long) > 1:
            groups.append((f"{long[0].upper()}-{long[-1].upper()}", per_run[per_run["scenario"].isin(long)]))
        groups += [(sc.upper(), per_run[per_run["scenario"] == sc]) for sc in scenarios]
        for name, part in groups:
            line = periodic_summary(part)
            if line:
                lines += ["", f"**{name}.** {line}"]
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------ main
# ------------------------------------------------------------------------------------------ setups side by side
def setups_table(evals: list[dict]):
    """One row per (scenario, setup, approach) with a Table I evaluation: the mean over seeds and its CI (Table I's
    number), the best seed (the paper's way: one selected run per cell), and, where the runs evaluated both actors
    (``eval.final_both_actors``), the mean of the target actor's and of the online actor's final evaluations."""
    import pandas as pd

    t1 = [s for s in evals if _is_table1(s)]
    rows = []  # one_per_seed's key has no setup: each setup is taken apart first
    for setup in sorted({s["setup"] for s in t1} - {None}):
        mine = one_per_seed([s for s in t1 if s["view"] == "main" and s["setup"] == setup])
        other = one_per_seed([s for s in t1 if s["view"] == "other_actor" and s["setup"] == setup])
        snaps = one_per_seed([s for s in t1 if s["view"] == "best_snapshot" and s["setup"] == setup])
        for scen, a in sorted({(s["scenario"], s["approach"]) for s in mine},
                              key=lambda k: (_scenario_order(k[0]), _approach_order(k[1]))):
            cell = [s for s in mine if s["scenario"] == scen and s["approach"] == a]
            alt = [s for s in other if s["scenario"] == scen and s["approach"] == a]
            snap = [float(s["success"]) for s in snaps if s["scenario"] == scen and s["approach"] == a]
            e = estimate([s["success"] for s in cell])
            best = max(cell, key=lambda s: (s["success"], -s["seed"]))
            by_actor = {}
            for s in [*cell, *alt]:
                by_actor.setdefault(s["actor"], []).append(float(s["success"]))
            rows.append({"scenario": scen, "setup": setup, "approach": a, "n_seeds": e["n"],
                         "seeds": sorted(s["seed"] for s in cell), "eval_actor": cell[0]["actor"],
                         "success_mean": e["mean"], "success_ci_low": e["ci_low"], "success_ci_high": e["ci_high"],
                         "best_seed": best["seed"], "best_success": float(best["success"]),
                         "target_actor_mean": _mean_or_none(by_actor.get("target")),
                         "online_actor_mean": _mean_or_none(by_actor.get("online")) if alt or cell[0]["actor"] ==
                         "online" else None,
                         "best_snapshot_mean": _mean_or_none(snap), "best_snapshot_max": max(snap) if snap else None,
                         "n_snapshots": len(snap), "paper_success": PAPER_TABLE1.get(scen, {}).get(a)})
    return pd.DataFrame(rows)


def _mean_or_none(xs):
    return float(np.mean(xs)) if xs else None


def write_setups_md(path, rows, main: str) -> None:
    """setups.md: per scenario, one row per setup (mean [CI]) and the paper's row; then the paper's way of
    reporting (best seed) and the target vs online actor."""
    approaches = [a for a in APPROACHES if a in set(rows["approach"])] if len(rows) else []
    head = "| Scenario | setup | " + " | ".join(LABELS.get(a, a) for a in approaches) + " |"
    sep = "|---|---|" + "---|" * len(approaches)

    def cell(scen, setup, fn):
        r = rows[(rows.scenario == scen) & (rows.setup == setup)]
        out = []
        for a in approaches:
            ra = r[r.approach == a]
            out.append("–" if ra.empty else fn(ra.iloc[0]))
        return out

    lines = [f"# The setups side by side (configs/setup/; the main tables report `{main}`)", "",
             "## Success % — mean [95% bootstrap CI] over seeds (n = seeds), as Table I", "", head, sep]
    scenarios = sorted(set(rows["scenario"]), key=_scenario_order) if len(rows) else []
    setups = sorted(set(rows["setup"]), key=lambda x: (x != main, x)) if len(rows) else []  # the main one first
    for scen in scenarios:
        for setup in setups:
            if not ((rows.scenario == scen) & (rows.setup == setup)).any():
                continue
            cells = cell(scen, setup, lambda r: f"{_fmt(r.success_mean, r.success_ci_low, r.success_ci_high, int(r.n_seeds))}"
                                                f" (n={int(r.n_seeds)})")
            lines.append(f"| {scen.upper()} | {setup} | " + " | ".join(cells) + " |")
        if scen in PAPER_TABLE1:
            lines.append(f"| {scen.upper()} | paper's Table I | "
                         + " | ".join(_paper(PAPER_TABLE1[scen].get(a)) for a in approaches) + " |")
    lines += ["", "## The paper's way of reporting: the best seed of each cell (success %, seed)", "",
              "The paper reports one run per cell, selected by hand. This view is not Table I, which keeps the mean.",
              "", head, sep]
    for scen in scenarios:
        for setup in setups:
            if ((rows.scenario == scen) & (rows.setup == setup)).any():
                lines.append(f"| {scen.upper()} | {setup} | " + " | ".join(
                    cell(scen, setup, lambda r: f"{r.best_success:.0f} (seed {int(r.best_seed)})")) + " |")
    lines += ["", "## The best periodic snapshot of each run (mean over seeds / best seed, success %)", "",
              "The authors tested one hand-picked snapshot per cell; `eval.final_best` runs the snapshot that the "
              "periodic 20-trial evaluations scored best through the 100-trial protocol (eval_final_best/). The "
              "best of many noisy evaluations overstates what a run learned. –: not evaluated.", "", head, sep]
    for scen in scenarios:
        for setup in setups:
            if ((rows.scenario == scen) & (rows.setup == setup)).any():
                lines.append(f"| {scen.upper()} | {setup} | " + " | ".join(cell(
                    scen, setup, lambda r: "–" if not r.n_snapshots else
                    f"{r.best_snapshot_mean:.1f} / {r.best_snapshot_max:.0f} (n={int(r.n_snapshots)})")) + " |")
    lines += ["", "## Final target actor / online actor (mean success % over seeds)", "",
              "The authors' evaluation agent ran the Polyak-averaged target actor (tau 1e-3); `eval.actor` says which "
              "one a setup's Table I row is, `eval.final_both_actors` evaluates the other one too. –: not evaluated.",
              "", head, sep]
    for scen in scenarios:
        for setup in setups:
            if ((rows.scenario == scen) & (rows.setup == setup)).any():
                lines.append(f"| {scen.upper()} | {setup} | " + " | ".join(cell(
                    scen, setup, lambda r: f"{_fmt(r.target_actor_mean)} / {_fmt(r.online_actor_mean)}")) + " |")
    pathlib.Path(path).write_text("\n".join(lines) + "\n")
