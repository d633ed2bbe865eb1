"""``python -m nav.report``: every table and figure of a results tree (``make_report``); what each one holds and
how the tree is read is in ``nav.reporting.tables``."""

from __future__ import annotations

import argparse
import json
import os
import pathlib

from nav.cli import user_errors
from nav.reporting.figures import fig_periodic, fig_setups, fig_training_reward, fig_trajectories
from nav.reporting.tables import (
    LABELS,
    MAIN_SETUP,
    compare,
    crashed_without_evaluation,
    find_crashed,
    find_evaluations,
    find_training_runs,
    learning_speed,
    main_setup,
    one_per_seed,
    periodic_table,
    sampled_table,
    setups_table,
    table1,
    table2,
    transfer_table,
    write_comparisons,
    write_learning_speed_md,
    write_periodic_md,
    write_sampled_md,
    write_setups_md,
    write_table1_md,
    write_table2_md,
    write_transfer_md,
)


def make_report(dirs, out=None) -> dict:
    """Build every table and figure; returns {name: path} of what was written."""
    dirs = [pathlib.Path(d) for d in dirs]
    for d in dirs:
        if not d.is_dir():
            raise FileNotFoundError(f"sweep dir {d} does not exist")
    out = pathlib.Path(out) if out is not None else dirs[0] / "report"
    out.mkdir(parents=True, exist_ok=True)
    everything = find_evaluations(dirs)
    crashed_all, runs_all = find_crashed(dirs), None
    setup = main_setup([s["setup"] for s in everything] + [c["setup"] for c in crashed_all])
    found = [s for s in everything if s["setup"] in (setup, None) and s["view"] == "main"]  # the main tables: one setup
    sampled = [s for s in found if s["action"] == "sample"]  # only in sampled.md: the tables are deterministic
    all_evals = [s for s in found if s["action"] != "sample"]  # every trial count: Table II shows the paper's 12 and 100
    evals = one_per_seed(all_evals)  # the rest: the evaluation with the most trials per seed
    crashed = crashed_without_evaluation([c for c in crashed_all if c["setup"] == setup], evals)
    runs_all = find_training_runs(dirs, evals)
    runs = [r for r in runs_all if r.get("setup", MAIN_SETUP) == setup]
    if not all_evals and not crashed:
        raise FileNotFoundError(f"no summary.json (nav.evaluate output) or crashed.json found under "
                                f"{', '.join(map(str, dirs))}")
    written = {}
    detail, wide, approaches = table1(evals, crashed)
    detail.to_csv(out / "table1_detail.csv", index=False)
    wide.rename(columns=LABELS).to_csv(out / "table1.csv")
    write_table1_md(out / "table1.md", detail, approaches, crashed)
    written.update(table1_md=out / "table1.md", table1_csv=out / "table1.csv")
    t2 = table2(all_evals)
    t2.to_csv(out / "table2.csv", index=False)
    write_table2_md(out / "table2.md", t2)
    written["table2_md"] = out / "table2.md"
    tr = transfer_table(evals)
    tr.to_csv(out / "transfer.csv", index=False)
    write_transfer_md(out / "transfer.md", tr)
    written["transfer_md"] = out / "transfer.md"
    write_comparisons(out, compare(evals))
    written["comparisons_md"] = out / "comparisons.md"
    sm = sampled_table(evals, sampled)
    sm.to_csv(out / "sampled.csv", index=False)
    write_sampled_md(out / "sampled.md", sm)
    written["sampled_md"] = out / "sampled.md"
    pt_runs, pt = periodic_table(runs, evals)
    pt_runs.to_csv(out / "periodic_runs.csv", index=False)
    pt.to_csv(out / "periodic.csv", index=False)
    write_periodic_md(out / "periodic.md", pt, pt_runs)
    written["periodic_md"] = out / "periodic.md"
    speed_runs, speed = learning_speed(runs)
    speed_runs.to_csv(out / "learning_speed_runs.csv", index=False)
    speed.to_csv(out / "learning_speed.csv", index=False)
    write_learning_speed_md(out / "learning_speed.md", speed)
    written.update(learning_speed_md=out / "learning_speed.md", learning_speed_csv=out / "learning_speed.csv")
    if fig_training_reward(runs, out / "fig4_training_reward.png"):
        written["fig4"] = out / "fig4_training_reward.png"
    if fig_periodic(runs, evals, out / "fig_periodic_success.png"):
        written["fig_periodic"] = out / "fig_periodic_success.png"
    for scen in sorted({s["scenario"] for s in evals}):
        p = out / f"fig5_trajectories_{pathlib.Path(scen).stem}.png"
        if fig_trajectories(evals, scen, p):
            written[f"fig5_{scen}"] = p
    if len({s["setup"] for s in everything} - {None}) > 1 or any(s["view"] != "main" for s in everything):
        rows = setups_table([s for s in everything if s["action"] != "sample"])
        rows.to_csv(out / "setups.csv", index=False)
        write_setups_md(out / "setups.md", rows, setup)
        written["setups_md"] = out / "setups.md"
        if fig_setups(runs_all, everything, out / "fig_setups_periodic.png"):
            written["fig_setups"] = out / "fig_setups_periodic.png"
    return written


def write_results_doc(report_dir, path, results_dir) -> pathlib.Path:
    """Write ``results_doc`` to ``path``."""
    pathlib.Path(path).write_text(results_doc(report_dir, path, results_dir))
    return pathlib.Path(path)


def results_doc(report_dir, path, results_dir) -> str:
    """``docs/results.md``: the report's Table I, Table II, the setups side by side and its figures, composed from
    the files ``make_report`` wrote into ``report_dir`` (nothing else), so the document cannot drift from the runs
    (a test composes it again from the committed report and compares). ``path``: where it goes (links are
    relative to it)."""
    report_dir, path = pathlib.Path(report_dir), pathlib.Path(path)
    rel = pathlib.Path(os.path.relpath(report_dir, path.parent))

    def section(name: str) -> list[str]:
        f = report_dir / name
        if not f.is_file():
            return []
        lines = f.read_text().rstrip("\n").splitlines()
        if lines and lines[0].startswith("# "):
            lines[0] = "#" + lines[0]  # one level down: the document has its own title
        return [*lines, "", f"([`{name}`]({(rel / name).as_posix()}), with its CSV)", ""]

    out = ["# Results", "",
           f"Written by `python -m nav.report {results_dir} --docs {'/'.join(path.parts[-2:])}` from the runs under "
           f"`{results_dir}`; do not edit by hand. What the numbers mean is in "
           f"[experiments/FINDINGS.md]({pathlib.Path(os.path.relpath('experiments/FINDINGS.md', path.parent)).as_posix()}).",
           ""]
    for name in ("table1.md", "table2.md", "setups.md", "sampled.md", "periodic.md"):
        out += section(name)
    figures = sorted(p.name for p in report_dir.glob("*.png"))
    if figures:
        out += ["## Figures", ""] + [f"![{n}]({(rel / n).as_posix()})" for n in figures] + [""]
    return "\n".join(out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nav.report", description="Paper tables and figures from "
                                 "evaluation and training directories")
    ap.add_argument("dirs", nargs="+", help="sweep / evaluation directories (searched recursively)")
    ap.add_argument("--out", default=None, help="output dir (default: <first dir>/report)")
    ap.add_argument("--docs", default=None, help="also write this markdown document of the tables and figures "
                                                  "(the repository's docs/results.md)")
    args = ap.parse_args(argv)
    with user_errors("nav.report"):  # no evaluations found, unreadable files: one line, exit 2
        written = make_report(args.dirs, args.out)
        if args.docs:
            written["docs"] = write_results_doc(pathlib.Path(written["table1_md"]).parent, args.docs, args.dirs[0])
    for k, v in written.items():
        print(f"{k}: {v}")
    print((pathlib.Path(written["table1_md"])).read_text())
    print(json.dumps({k: str(v) for k, v in written.items()}))
