"""One command for the whole paper: train the sweep, evaluate everything, write the report (SPEC §4, §6).

    python -m nav.paper                       # paper budget: 8 approaches x S1-S4 x 3 seeds, 100-trial evals
    python -m nav.paper --quick               # smoke budget: 1 seed, 2 000 frames per run, 1 trial per target
    python -m nav.paper --dry-run             # print the commands, run nothing
    python -m nav.paper --jobs 4 --seeds 0 1 2 3 4 --approaches pdsrl_p ddpg --scenarios s3

Steps (each one a subprocess, so a crash of one run does not take the sweep down; finished steps are skipped
when re-run, so the command is resumable):

1. train: ``python -m nav.train agent=<a> scenario=<s> seed=<k> hydra.run.dir=<out>/train/<a>/<s>/seed<k>``
   (skipped when ``checkpoints/final.pt`` exists);
2. evaluate (SPEC §6): each model on its training scenario (100 trials), the S3 models also on ``extra``
   with 3 trials per target (paper Table II: 12 trials), and the BBA on every scenario:
   ``python -m nav.evaluate checkpoint=<run> scenario=<s> out_dir=<out>/eval/<a>/<s>/seed<k>``
   (skipped when ``summary.json`` exists);
3. report: ``python -m nav.report <out> --out <out>/report`` (always re-run).

The layout written is the one ``nav.report`` documents.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

LEARNED = ("ddpg", "sac", "ddpg_p", "sac_p", "pddrl", "pdsrl", "pddrl_p", "pdsrl_p")
SCENARIOS = ("s1", "s2", "s3", "s4")
EXTRA_FROM = "s3"  # Table II: models trained on S3 run on the extra scenario
#: --quick: a smoke test of the whole pipeline, not a result (2 000 frames cannot learn S2-S4).
QUICK_TRAIN = (
    "scenario.total_frames=2000",
    "collector.init_random_frames=400",
    "eval.every_frames=0",
    "eval.final_trials_per_target=1",
    "checkpoint.every_frames=0",
    "checkpoint.save_replay=false",
    "log_every_frames=400",
    "progress=false",
)


def build_steps(out: Path, approaches, scenarios, seeds, *, quick=False, trials_per_target=25, extra_trials=3,
                train_args=(), python=sys.executable):
    """The sweep as three lists of (command, done_marker) in run order: train, evaluate, report."""
    out = Path(out)
    tpt = 1 if quick else trials_per_target
    extra_tpt = 1 if quick else extra_trials
    train, evals = [], []
    for a in approaches:
        for s in scenarios:
            for k in seeds:
                run = out / "train" / a / s / f"seed{k}"
                cmd = [python, "-m", "nav.train", f"agent={a}", f"scenario={s}", f"seed={k}", f"hydra.run.dir={run}"]
                cmd += list(QUICK_TRAIN if quick else ()) + list(train_args)
                train.append((cmd, run / "checkpoints" / "final.pt"))
                targets = [(s, tpt)] + ([("extra", extra_tpt)] if s == EXTRA_FROM else [])
                for es, n in targets:
                    ev = out / "eval" / a / es / f"seed{k}"
                    evals.append(([python, "-m", "nav.evaluate", f"checkpoint={run}", f"scenario={es}", f"seed={k}",
                                   f"eval.trials_per_target={n}", f"out_dir={ev}"], ev / "summary.json"))
    for s in [*scenarios, "extra"]:
        for k in seeds:
            ev = out / "eval" / "bba" / s / f"seed{k}"
            n = extra_tpt if s == "extra" else tpt
            evals.append(([python, "-m", "nav.evaluate", "agent=bba", f"scenario={s}", f"seed={k}",
                           f"eval.trials_per_target={n}", f"out_dir={ev}"], ev / "summary.json"))
    report = [([python, "-m", "nav.report", str(out), "--out", str(out / "report")], None)]
    return train, evals, report


def _run_all(steps, jobs: int, log_dir: Path) -> list[str]:
    """Run the commands whose marker is missing, ``jobs`` at a time; return the failed commands."""
    todo = [(cmd, m) for cmd, m in steps if m is None or not Path(m).exists()]
    failed = []
    log_dir.mkdir(parents=True, exist_ok=True)

    def one(i_cmd):
        i, (cmd, _) = i_cmd
        log = log_dir / f"{i:04d}.log"
        print(f"[nav.paper] {shlex.join(cmd)}  (log {log})", flush=True)
        with open(log, "w") as f:
            rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT)
        if rc != 0:
            print(f"[nav.paper] FAILED rc={rc}: {shlex.join(cmd)}; see {log}", flush=True)
            failed.append(shlex.join(cmd))

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        list(pool.map(one, enumerate(todo)))
    return failed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nav.paper", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/paper", help="sweep directory (default runs/paper)")
    ap.add_argument("--quick", action="store_true", help="smoke budget: 1 seed, 2000 frames, 1 trial per target")
    ap.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="training seeds (default 0 1 2; --quick: 0)")
    ap.add_argument("--approaches", nargs="+", default=list(LEARNED), choices=list(LEARNED))
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    ap.add_argument("--trials-per-target", type=int, default=25, help="evaluation trials per target (paper: 25)")
    ap.add_argument("--jobs", type=int, default=1, help="training runs in parallel (each uses 4 collector workers)")
    ap.add_argument("--skip-train", action="store_true", help="only evaluate existing runs and report")
    ap.add_argument("--train-arg", action="append", default=[], help="extra Hydra override for every training run")
    args = ap.parse_args(argv)
    seeds = args.seeds if args.seeds is not None else ([0] if args.quick else [0, 1, 2])
    out = Path(args.out)
    train, evals, report = build_steps(out, args.approaches, args.scenarios, seeds, quick=args.quick,
                                       trials_per_target=args.trials_per_target, train_args=args.train_arg)
    if args.skip_train:
        train = []
    if args.dry_run:
        for name, steps in (("train", train), ("evaluate", evals), ("report", report)):
            print(f"# {name}: {len(steps)} command(s)")
            for cmd, _ in steps:
                print(shlex.join(cmd))
        return 0
    failed = _run_all(train, args.jobs, out / "logs" / "train")
    failed += _run_all([(c, m) for c, m in evals if _checkpoint_ready(c)], max(args.jobs, 1), out / "logs" / "eval")
    failed += _run_all(report, 1, out / "logs" / "report")
    if failed:
        print(f"[nav.paper] {len(failed)} command(s) failed:\n  " + "\n  ".join(failed))
        return 1
    print(f"[nav.paper] done: {out / 'report' / 'table1.md'}")
    return 0


def _checkpoint_ready(cmd) -> bool:
    """Evaluate a checkpoint only if its training run finished (BBA always)."""
    for a in cmd:
        if a.startswith("checkpoint="):
            run = Path(a.split("=", 1)[1])
            return (run / "checkpoints" / "final.pt").exists()
    return True


if __name__ == "__main__":
    sys.exit(main())
