"""The README's sweep mode: ``python -m nav.train -m hydra/launcher=joblib_local collector.learner_threads=1 ...``
runs the sweep's jobs side by side, each a complete run (``experiments/bench_sweep_mode.py``
measures it). Before ``nav.collectors._set_start_method`` every such job died with "A non-serializable object
was passed to the collector workers" (torchrl took joblib's "loky" start method for its collector workers)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from test_train import ROOT, TINY  # tests/test_train.py


def test_joblib_sweep_runs_jobs_side_by_side(tmp_path):
    overrides = [o for o in TINY if not o.startswith("collector.learner_threads")]
    cmd = [
        sys.executable, "-m", "nav.train", "-m", *overrides, "agent=pddrl_p", "seed=0,1",
        "hydra/launcher=joblib_local", "hydra.launcher.n_jobs=2", "collector.learner_threads=1",
        "collector.num_workers=1", f"hydra.sweep.dir={tmp_path}", "hydra.sweep.subdir=seed${seed}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for seed in (0, 1):
        summary = json.loads((tmp_path / f"seed{seed}" / "summary.json").read_text())
        assert summary["seed"] == seed and summary["frames"] >= 300
        assert summary["final_eval"]["success"] + summary["final_eval"]["collision"] + summary["final_eval"][
            "timeout"] == 100
