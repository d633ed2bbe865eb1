"""Runs that never lie: NaN stops a run, damaged checkpoints are refused, bad settings are named before anything
starts, user errors are one line (exit 2), SIGINT/SIGTERM keep the run, a blocked goal region ends at once.

The subprocess tests start real ``python -m nav.train`` runs with the tiny budget of tests/test_train.py.
"""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from test_train import ROOT, TINY, make_cfg

from nav.checkpoint import (
    CheckpointError,
    atomic_save,
    check_compatible,
    load_checkpoint,
    load_policy,
    nonfinite_tensors,
)
from nav.logging import METRIC_COLUMNS, MetricsCSV
from nav.train import train, validate_cfg


def run_cli(*args, timeout=180, **kw):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    env.pop("NAV_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "nav.train", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=env, **kw)


# ----------------------------------------------------------------------------------------------- NaN / inf
def test_metrics_csv_writes_nan_and_inf(tmp_path):
    m = MetricsCSV(tmp_path / "metrics.csv")
    m.write({"frames": 100, "loss_value": float("nan"), "loss_actor": float("inf"), "alpha": None})
    m.close()
    row = next(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert row["loss_value"] == "nan" and row["loss_actor"] == "inf" and row["alpha"] == ""
    assert list(row) == list(METRIC_COLUMNS)


def test_diverged_run_stops_loudly(tmp_path):
    """optim.lr=1e3 used to exit 0 with NaN weights and a '0 % success' evaluation."""
    out = run_cli(*TINY, "agent=pdsrl", "optim.lr=1e3", "collector.total_frames=2000", "eval.every_frames=0",
                  f"hydra.run.dir={tmp_path}")
    assert out.returncode == 1, out.stderr[-2000:]
    msg = out.stderr
    assert "non-finite" in msg and "at frame" in msg and "Last good checkpoint" in msg
    assert not (tmp_path / "summary.json").exists() and not (tmp_path / "eval_final").exists()
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    bad = [r for r in rows if r["nonfinite_updates"]]
    assert bad and any(r[k] in ("nan", "inf", "-inf") for r in bad for k in ("loss_actor", "loss_value", "loss_alpha"))
    last = tmp_path / "checkpoints" / "last.pt"
    if last.exists():  # whatever was checkpointed before the divergence holds finite weights
        assert not nonfinite_tensors(load_checkpoint(last)["state"]["loss"])


def test_skip_bad_batches_up_to_n(tmp_path):
    """With optim.max_nonfinite_updates=N the run skips N bad batches, then stops (the count is reported)."""
    out = run_cli(*TINY, "agent=pdsrl", "optim.lr=1e3", "collector.total_frames=2000", "eval.every_frames=0",
                  "optim.max_nonfinite_updates=3", f"hydra.run.dir={tmp_path}")
    assert out.returncode == 1
    assert out.stderr.count("skipped a non-finite update") == 3


def _fake_checkpoint(tmp_path, cfg, poison=False, mean_std=None):
    from torchrl.data import Bounded

    from nav.agents import make_agent
    from nav.checkpoint import FORMAT

    agent = make_agent(cfg, Bounded(-1.0, 1.0, shape=(2,)))
    state = agent.loss_module.state_dict()
    if poison:
        next(v for v in state.values() if v.is_floating_point()).fill_(float("nan"))
    if mean_std is not None:
        state["mean_std"] = torch.tensor(mean_std)
    path = tmp_path / "checkpoints" / "final.pt"
    atomic_save({"format": FORMAT, "agent": cfg.agent.name, "algo": cfg.agent.algo, "scenario": "s1",
                 "cfg": OmegaConf.to_container(cfg, resolve=True), "frames": 1, "updates": 1,
                 "state": {"loss": state, "optim": {}}}, path)
    return path


def test_evaluation_refuses_nonfinite_weights(tmp_path):
    cfg = make_cfg("agent=sac")
    load_policy(_fake_checkpoint(tmp_path, cfg))
    with pytest.raises(CheckpointError, match="non-finite weights"):
        load_policy(_fake_checkpoint(tmp_path, cfg, poison=True))


def test_pdsrl_checkpoint_with_the_old_nan_sentinel_loads(tmp_path):
    """Checkpoints from before the -1 sentinel hold an all-NaN DSAC-T ``mean_std`` (the S1 seed-0 sweep runs): they
    are healthy and load; a partly-NaN one is still refused."""
    nan = float("nan")
    cfg = make_cfg("agent=pdsrl")
    load_policy(_fake_checkpoint(tmp_path, cfg, mean_std=[nan, nan]))
    with pytest.raises(CheckpointError, match="mean_std"):
        load_policy(_fake_checkpoint(tmp_path, cfg, mean_std=[nan, 1.0]))


# ----------------------------------------------------------------------------------------------- checkpoints
def test_damaged_checkpoint_is_refused(tmp_path):
    """4 KiB overwritten inside a tensor: torch.load alone accepts it (changed weights); the checksum does not."""
    p = tmp_path / "last.pt"
    atomic_save({"format": 1, "state": {"w": torch.randn(100_000)}}, p)
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = os.urandom(4096)
    p.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        load_checkpoint(p)
    import io
    torch.load(io.BytesIO(bytes(data[40:])), weights_only=False)  # what used to be accepted silently


def _ckpt_for(cfg, **over):
    c = OmegaConf.to_container(cfg, resolve=True)
    return {"agent": cfg.agent.name, "algo": cfg.agent.algo, "scenario": "s1", "cfg": c, "path": "x/last.pt",
            "replay": {}, **over}


def test_resume_with_other_network_or_smaller_replay_is_refused():
    cfg = make_cfg("agent=sac")
    check_compatible(_ckpt_for(cfg), cfg)
    with pytest.raises(CheckpointError, match=r"agent\.hidden=\[32, 32\].*agent\.hidden=\[64, 64\]"):
        check_compatible(_ckpt_for(cfg), make_cfg("agent=sac", "agent.hidden=[64,64]"))
    with pytest.raises(CheckpointError, match=r"replay\.size=1000 is smaller.*replay\.size=2000"):
        check_compatible(_ckpt_for(cfg), make_cfg("agent=sac", "replay.size=1000"))
    check_compatible(_ckpt_for(cfg), make_cfg("agent=sac", "replay.size=4000"))  # a larger buffer is fine


def test_resume_under_another_setup_names_the_setup():
    """A run trained under setup=paper (every run before the default changed) resumed with the default setup: the
    refusal names both setups, not the first of the keys they set differently."""
    paper = make_cfg("agent=sac", "setup=paper")
    with pytest.raises(CheckpointError, match=r"setup=paper, but this run has setup=authors_fixed.*with setup=paper"):
        check_compatible(_ckpt_for(paper), make_cfg("agent=sac"))
    old = _ckpt_for(paper)
    del old["cfg"]["setup"]  # written before the setup group existed: the paper setup
    check_compatible(old, paper)


# ----------------------------------------------------------------------------------------------- validation
@pytest.mark.parametrize(("override", "names"), [
    ("env.max_steps=-1", ("env.max_steps", "-1")),
    ("env.goal_radius=-1", ("env.goal_radius", "-1")),
    ("replay.size=16", ("replay.size=16", "optim.batch_size=32")),
    ("eval.final_trials_per_target=0", ("eval.final_trials_per_target", "0")),
    ("optim.batch_size=3.7", ("optim.batch_size", "3.7", "integer")),
    ("optim.batch_size=abc", ("optim.batch_size", "abc")),
    ("collector.learner_threads=0", ("collector.learner_threads", "0")),
    ("collector.start_method=fork", ("collector.start_method", "fork", "forkserver, spawn")),
])
def test_bad_settings_are_named_up_front(override, names):
    with pytest.raises(ValueError) as e:
        validate_cfg(make_cfg(override))
    assert all(n in str(e.value) for n in names), str(e.value)


def test_user_error_is_one_line_with_exit_2(tmp_path):
    out = run_cli("env.goal_radius=-1", f"hydra.run.dir={tmp_path}", "logger=none", timeout=120)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and "HYDRA_FULL_ERROR" not in out.stderr
    assert "nav.train: error: env.goal_radius=-1" in out.stderr
    dbg = run_cli("env.goal_radius=-1", f"hydra.run.dir={tmp_path}", "logger=none", "--debug", timeout=120)
    assert dbg.returncode != 0 and "Traceback" in dbg.stderr


def test_broken_scenario_yaml_names_the_file(tmp_path):
    from nav.scenarios import MJCF_DIR, load_scenario

    xml = tmp_path / "arena.xml"
    xml.write_text((MJCF_DIR / "s1.xml").read_text().replace('file="robot.xml"', f'file="{MJCF_DIR / "robot.xml"}"'))
    (tmp_path / "arena.yaml").write_text("start_pose: [0, 0, 0\ntargets: [[1, 1]]\n")
    with pytest.raises(ValueError, match=r"arena\.yaml.*not valid YAML"):
        load_scenario(xml)


# ----------------------------------------------------------------------------------------------- no hangs
def blocked_scenario(tmp_path) -> Path:
    """S1 plus a box over the whole goal region: no free training goal exists (issue: the run hung forever)."""
    from nav.scenarios import MJCF_DIR

    xml = (MJCF_DIR / "s1.xml").read_text().replace('file="robot.xml"', f'file="{MJCF_DIR / "robot.xml"}"')
    box = '<geom name="blocker" type="box" pos="0 0.9 0.2" size="1.9 0.5 0.2"/>'
    xml = xml.replace("</worldbody>", f"{box}</worldbody>", 1)
    (tmp_path / "blocked.xml").write_text(xml)
    (tmp_path / "blocked.yaml").write_text("start_pose: [0.0, -1.0, 0.0]\ntargets: [[-1.5, -1.5], [1.5, -1.5]]\n"
                                           "goal_region: [-1.6, 1.6, 0.6, 1.2]\n")
    return tmp_path / "blocked.xml"


def test_blocked_goal_region_fails_at_once(tmp_path):
    xml = blocked_scenario(tmp_path)
    t0 = time.monotonic()
    out = run_cli(*TINY, f"scenario.name={xml}", f"hydra.run.dir={tmp_path / 'run'}", timeout=60)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "could not sample free training goals" in out.stderr and "Traceback" not in out.stderr
    assert time.monotonic() - t0 < 60


# ----------------------------------------------------------------------------------------------- signals
def _start_run(tmp_path, frames=40_000):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    args = [*TINY, "agent=ddpg", f"collector.total_frames={frames}", "eval.every_frames=0",
            "checkpoint.every_frames=1000000", f"hydra.run.dir={tmp_path}"]
    # a process group of its own, so os.killpg reaches the workers too, as Ctrl-C in a terminal does
    return subprocess.Popen([sys.executable, "-m", "nav.train", *args], cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_rows(tmp_path, n, timeout=120):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        p = tmp_path / "metrics.csv"
        if p.exists() and len(p.read_text().splitlines()) > n:
            return
        time.sleep(0.2)
    raise AssertionError("the run wrote no metrics")


def _children_gone(pgid, timeout=10.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    return False


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_writes_last_checkpoint_and_resumes(tmp_path, sig):
    p = _start_run(tmp_path)
    _wait_for_rows(tmp_path, 3)  # at least 300 frames trained
    os.killpg(p.pid, sig) if sig == signal.SIGINT else p.send_signal(sig)  # Ctrl-C reaches the whole group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + sig, err[-2000:]
    assert f"resume with resume={tmp_path}" in err
    ck = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ck["frames"] >= 300 and ck["replay"] is not None
    assert _children_gone(p.pid), "workers outlived their parent"
    out = run_cli(*TINY, "agent=ddpg", f"collector.total_frames={ck['frames'] + 200}", "eval.every_frames=0",
                  f"resume={tmp_path}", "hydra.run.dir=/tmp/ignored_nav_resume")
    assert out.returncode == 0, out.stderr[-2000:]
    assert load_checkpoint(tmp_path / "checkpoints" / "final.pt")["frames"] == ck["frames"] + 200


def test_second_ctrl_c_exits_at_once(tmp_path):
    p = _start_run(tmp_path)
    _wait_for_rows(tmp_path, 2)
    os.killpg(p.pid, signal.SIGINT)
    time.sleep(0.5)  # two signals within microseconds reach Python's handler as one
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    p.communicate(timeout=30)
    assert p.returncode == 128 + signal.SIGINT
    assert time.monotonic() - t0 < 10
    assert _children_gone(p.pid)


def test_resume_after_final_checkpoint_only_evaluates(tmp_path):
    """Interrupted during the final evaluation: resume runs just that (no 'nothing to resume' dead end)."""
    cfg = make_cfg("agent=ddpg", "eval.every_frames=0")
    train(cfg, tmp_path)
    (tmp_path / "summary.json").unlink()
    s = train(make_cfg("agent=ddpg", "eval.every_frames=0", f"resume={tmp_path}"), tmp_path / "x")
    assert s["frames"] == 300 and (tmp_path / "summary.json").exists() and not math.isnan(s["final_eval"]["success"])
    with pytest.raises(CheckpointError, match="nothing to resume"):
        train(make_cfg("agent=ddpg", "eval.every_frames=0", f"resume={tmp_path}"), tmp_path / "x")


def test_a_run_dir_has_one_trainer_at_a_time(tmp_path):
    """A second trainer of the same run dir (a sweep started twice) is refused while the first holds the lock."""
    from nav.sweep import paper
    from nav.train import RunLock

    assert not RunLock.held(tmp_path)
    lock = RunLock(tmp_path)
    try:
        assert RunLock.held(tmp_path) and paper.run_state(tmp_path) == "running"
        with pytest.raises(CheckpointError, match="being trained by another process"):
            train(make_cfg("agent=ddpg"), tmp_path)
    finally:
        lock.release()
    assert not RunLock.held(tmp_path) and paper.run_state(tmp_path) == "new"
