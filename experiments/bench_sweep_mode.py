"""Sweep mode: K short training runs one after the other vs side by side (Hydra's joblib launcher, 1 learner thread
each), in runs per hour, on this machine.

Usage: python -m experiments.bench_sweep_mode [--frames 3000] [--agent pddrl_p] [--runs 2] [--out DIR]

Sequential: ``python -m nav.train agent=A seed=i collector.total_frames=F`` for i < K, one at a time, with the
default ``collector.learner_threads: auto`` (all cores when alone). Side by side: one
``python -m nav.train -m hydra/launcher=joblib_local hydra.launcher.n_jobs=K collector.learner_threads=1
seed=0,..,K-1 ...``. Same runs, same frames; the figure of merit is runs per hour (K / wall time) and the ratio
side-by-side / sequential. Each run keeps its 4 collector workers and its evaluation thread, so this measures the
whole pipeline, not the learner alone (``bench_threads.py`` does that). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--agent", default="pddrl_p")
    ap.add_argument("--scenario", default="s1")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--out", default=None, help="run directories (default: a temporary directory)")
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="bench_sweep_mode_"))
    common = [
        "setup=paper", f"agent={args.agent}", f"scenario={args.scenario}", f"collector.total_frames={args.frames}",
        "logger=none", "progress=false", "eval.every_frames=0", "eval.final_trials_per_target=1",
    ]
    py = [sys.executable, "-m", "nav.train"]
    seq = 0.0
    for i in range(args.runs):
        seq += run([*py, *common, f"seed={i}", f"hydra.run.dir={out}/seq/seed{i}"])
        print(f"sequential run {i}: {seq:.1f} s so far", flush=True)
    seeds = ",".join(str(i) for i in range(args.runs))
    par = run([
        *py, "-m", *common, f"seed={seeds}", "hydra/launcher=joblib_local", f"hydra.launcher.n_jobs={args.runs}",
        "collector.learner_threads=1", f"hydra.sweep.dir={out}/par", "hydra.sweep.subdir=seed${seed}",
    ])
    print(f"side by side: {par:.1f} s", flush=True)
    res = {
        "agent": args.agent, "scenario": args.scenario, "frames": args.frames, "runs": args.runs,
        "sequential_s": round(seq, 1), "side_by_side_s": round(par, 1),
        "runs_per_hour_sequential": round(args.runs / seq * 3600, 2),
        "runs_per_hour_side_by_side": round(args.runs / par * 3600, 2),
        "side_by_side_over_sequential": round(seq / par, 3),
    }
    print(json.dumps(res))


if __name__ == "__main__":
    main()
