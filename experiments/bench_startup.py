"""Collector start-up: the same short training in one process, its workers spawned or forked from a forkserver.

Usage: python -m experiments.bench_startup [--agent ddpg] [--workers 2] [--repeats 2]

Each repeat trains ``--agent`` on S1 for 300 frames (``nav.train.train``, 2 workers, one learner thread, no
logger), once per ``collector.start_method``, alternating ``spawn``, ``forkserver``, ``spawn``, ... in one process.
A spawned worker imports torch, torchrl and mujoco again; a forked one starts with them loaded
(``nav.collectors.FORKSERVER_PRELOAD``). The first forkserver run also starts the server, so it is reported apart.
The runs must give the same metrics (the workers seed themselves); the last line is one JSON object with the
times and the ratio spawn / warm forkserver.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

from nav.resources import config_dir

SHORT = ["scenario=s1", "device=cpu", "logger=none", "progress=false", "collector.total_frames=300",
         "collector.frames_per_batch=100", "collector.envs_per_worker=1", "collector.init_random_frames=100",
         "optim.batch_size=32", "optim.utd_ratio=0.5", "replay.size=2000", "agent.hidden=[32,32]",
         "env.max_steps=40", "eval.every_frames=0", "eval.final_trials_per_target=1", "checkpoint.every_frames=200",
         "log_every_frames=100", "collector.learner_threads=1", "optim.compile=false"]


def one_run(agent: str, workers: int, method: str) -> tuple[float, list]:
    from nav.train import train

    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose("train", overrides=["setup=paper", *SHORT, f"agent={agent}",
                                          f"collector.num_workers={workers}", f"collector.start_method={method}"])
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        train(cfg, Path(d))
        seconds = time.perf_counter() - t
        with open(Path(d) / "metrics.csv", newline="") as f:
            rows = [[r[k] for k in ("frames", "updates", "loss_value", "q_mean")] for r in csv.DictReader(f)]
    return seconds, rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="ddpg")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    times, metrics = {"spawn": [], "forkserver": []}, set()
    for _ in range(args.repeats):
        for method in ("spawn", "forkserver"):
            s, rows = one_run(args.agent, args.workers, method)
            times[method].append(round(s, 2))
            metrics.add(json.dumps(rows))
            print(f"{method:>10}: {s:6.1f} s", flush=True)
    first, warm = times["forkserver"][0], times["forkserver"][1:]
    out = {"agent": args.agent, "workers": args.workers, "spawn_s": times["spawn"], "forkserver_first_s": first,
           "forkserver_warm_s": warm, "same_metrics": len(metrics) == 1,
           "spawn_over_warm_forkserver": (round(statistics.mean(times["spawn"]) / statistics.mean(warm), 2)
                                          if warm else None)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
