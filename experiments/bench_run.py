"""Whole training runs, the defaults vs a baseline setting, started side by side on this machine (the question:
"the whole S1 run of PDSRL-P in <= 40 % of the fp32 run's wall time").

Usage: python -m experiments.bench_run [--agent pdsrl_p] [--scenario s1] [--frames <paper budget>] [--seed 0]
                                       [--baseline "optim.precision=fp32 optim.compile=false optim.fused=false"]
                                       [--extra "<overrides of both runs>"] [--out DIR]

Both runs are the full pipeline (``python -m nav.train``: 4 collector workers, the periodic evaluations, the final
100-trial evaluation), same agent, scenario, seed and frames, each with ``collector.learner_threads=1`` and started
at the same moment, so that the two cores give each one learner thread and both see the same machine (a shared VM
drifts by up to ~30 % between minutes: timing them one after the other would compare two machines). Stop any other
training first. The figure of merit is wall time (the process's, and ``summary.json``'s ``wall_time_s``) and its
ratio defaults / baseline; also updates/s (the learner's own rate) and the final evaluation. The two runs differ
in arithmetic, so after their weights first differ they collect different data and their evaluations differ in
length (a timed-out trial is 500 steps): the wall-time ratio includes that, the updates/s ratio does not.
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FP32_EAGER = "optim.precision=fp32 optim.compile=false optim.fused=false"  # the old default


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="pdsrl_p")
    ap.add_argument("--scenario", default="s1")
    ap.add_argument("--frames", type=int, default=None, help="collector.total_frames (default: the scenario's budget)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baseline", default=FP32_EAGER, help="Hydra overrides of the baseline run")
    ap.add_argument("--extra", default="", help="Hydra overrides of both runs (e.g. a short smoke test's evaluations)")
    ap.add_argument("--out", default=None, help="run directories (default: a temporary directory)")
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="bench_run_"))
    common = ["setup=paper", f"agent={args.agent}", f"scenario={args.scenario}", f"seed={args.seed}", "logger=csv",
              "progress=false", "collector.learner_threads=1"]
    if args.frames:
        common.append(f"collector.total_frames={args.frames}")
    common += shlex.split(args.extra)
    runs = {"defaults": [], "baseline": shlex.split(args.baseline)}
    out.mkdir(parents=True, exist_ok=True)
    procs, t0 = {}, time.perf_counter()
    for name, extra in runs.items():
        log = open(out / f"{name}.log", "w")  # noqa: SIM115 - closed when the run ends
        cmd = [sys.executable, "-m", "nav.train", *common, *extra, f"hydra.run.dir={out / name}"]
        print("start:", " ".join(cmd[2:]), flush=True)
        procs[name] = (subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT), log)
    wall = {}
    while len(wall) < len(procs):
        for name, (p, log) in procs.items():
            if name not in wall and p.poll() is not None:
                wall[name] = time.perf_counter() - t0
                log.close()
                if p.returncode:
                    raise SystemExit(f"{name} run failed (rc={p.returncode}); see {out / name}.log")
                print(f"{name}: done in {wall[name]:.0f} s", flush=True)
        time.sleep(2)
    res = {"agent": args.agent, "scenario": args.scenario, "seed": args.seed, "baseline_overrides": args.baseline}
    for name in runs:
        s = json.loads((out / name / "summary.json").read_text())
        res[name] = {"process_wall_s": round(wall[name], 1), "wall_time_s": round(s["wall_time_s"], 1),
                     "updates": s["updates"], "updates_per_s": round(s["updates_per_s"], 2),
                     "precision": s.get("precision"), "compile": s.get("compile"), "fused": s.get("fused"),
                     "final_eval": s["final_eval"]}
    d, b = res["defaults"], res["baseline"]
    res["wall_ratio"] = round(d["process_wall_s"] / b["process_wall_s"], 3)
    res["updates_per_s_ratio"] = round(d["updates_per_s"] / b["updates_per_s"], 3)
    print(f"defaults / baseline: wall time {res['wall_ratio']:.2f}x, learner updates/s {res['updates_per_s_ratio']:.2f}x")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
