"""nav.evaluation.protocol and the nav.evaluate CLI (docs/design.md §6): seeded determinism, lidar noise and its record, trial
bookkeeping, checkpoint loading and its errors, the CLI's outputs and the rerun recording
(``rerun rrd verify`` / ``rerun rrd print``)."""

import json
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from nav.evaluation.cli import load_eval_policy
from nav.evaluation.protocol import evaluate_policy

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


def agent_cfg(name="ddpg"):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(CONFIGS), version_base=None):
        return compose("train", overrides=[f"agent={name}", "scenario=s1"])


@pytest.fixture(scope="module")
def agent():
    from torchrl.data import Bounded

    from nav.agents import make_agent

    torch.manual_seed(0)
    cfg = agent_cfg("ddpg")
    return make_agent(cfg, Bounded(-1.0, 1.0, shape=(2,))), cfg


def test_learned_policy_is_deterministic_for_a_seed(agent):
    ag, _ = agent
    a, sa = evaluate_policy(ag.policy_eval, "s2", trials_per_target=2, seed=3)
    b, sb = evaluate_policy(ag.policy_eval, "s2", trials_per_target=2, seed=3)
    pd.testing.assert_frame_equal(a, b)
    np.testing.assert_array_equal(a.attrs["poses"], b.attrs["poses"])
    assert {k: sa[k] for k in ("success", "collision", "timeout")} == {k: sb[k] for k in ("success", "collision", "timeout")}


def test_noise_knob_seeded_and_makes_trials_differ():
    kw = dict(trials_per_target=3, range_noise_std=0.05, max_steps=120)
    a, _ = evaluate_policy("bba", "s2", seed=1, **kw)
    b, _ = evaluate_policy("bba", "s2", seed=1, **kw)
    c, _ = evaluate_policy("bba", "s2", seed=2, **kw)
    pd.testing.assert_frame_equal(a, b)
    assert not np.allclose(a["path_length"], c["path_length"])
    # noise-free: the trials of one target are identical (deterministic policy, paper protocol)
    d, _ = evaluate_policy("bba", "s2", seed=1, trials_per_target=3, max_steps=120)
    for _, g in d.groupby("target_index"):
        assert g["steps"].nunique() == 1 and g["path_length"].nunique() == 1


def test_paper_noise_makes_the_trials_of_a_target_differ_reproducibly():
    """With the paper's 0.01 m lidar noise the 25 trials of one target take different paths (the BBA's sector
    thresholds flip near obstacles), and the same eval seed repeats the evaluation exactly."""
    a, sa = evaluate_policy("bba", "s2", trials_per_target=25, seed=4, range_noise_std=0.01, max_steps=150)
    b, sb = evaluate_policy("bba", "s2", trials_per_target=25, seed=4, range_noise_std=0.01, max_steps=150)
    pd.testing.assert_frame_equal(a, b)
    np.testing.assert_array_equal(a.attrs["poses"], b.attrs["poses"])
    assert sa["env"]["range_noise_std"] == 0.01 and sa["eval_seed"] == 4
    differ = a.groupby("target_index")["path_length"].nunique()
    assert (differ > 1).any(), differ


def test_summary_records_the_envs_own_knobs(tmp_path):
    """summary.json says which noise an evaluation had, also when no knob was passed (read from the env)."""
    from nav.envs import make_env

    _, s = evaluate_policy("bba", "s1", trials_per_target=1, seed=0, max_steps=5, out_dir=tmp_path)
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["env"]["range_noise_std"] == 0.0 and written["env"]["beam_dropout"] == 0.0
    assert written["env"]["max_steps"] == 5 and written["env"]["w_range"] == [-1.0, 1.0]
    env = make_env("s1", num_envs=4, range_noise_std=0.03, beam_dropout=0.1, max_steps=5)  # knobs only in env
    _, s = evaluate_policy("bba", "s1", trials_per_target=1, seed=0, env=env)
    assert s["env"]["range_noise_std"] == 0.03 and s["env"]["beam_dropout"] == 0.1


def test_cli_bba_defaults_to_the_paper_noise(tmp_path):
    """python -m nav.evaluate agent=bba runs with env_defaults (0.01 m lidar noise) unless env: overrides it."""
    from omegaconf import OmegaConf

    from nav.evaluation.cli import CONFIG_FILE, run

    base = OmegaConf.load(CONFIG_FILE)
    base.pop("hydra")
    common = {"scenario": "s2", "eval": {"trials_per_target": 2, "record": False}, "env": {"max_steps": 60}}
    s = run(OmegaConf.merge(base, common, {"out_dir": str(tmp_path / "a")}))
    assert s["env"]["range_noise_std"] == 0.01
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["env"]["range_noise_std"] == 0.01
    s = run(OmegaConf.merge(base, common, {"out_dir": str(tmp_path / "b"), "env": {"range_noise_std": 0.0}}))
    assert s["env"]["range_noise_std"] == 0.0


def test_trial_counts_and_shares_add_up():
    trials, s = evaluate_policy("bba", "s3", trials_per_target=2, seed=0)
    assert len(trials) == s["trials"] == 8
    assert trials.groupby("target_index").size().tolist() == [2, 2, 2, 2]
    assert s["success"] + s["collision"] + s["timeout"] == pytest.approx(100.0)
    assert s["success"] == pytest.approx(100.0 * (trials["outcome"] == "goal").mean())
    assert sum(t["trials"] for t in s["per_target"]) == 8
    assert ((trials["steps"] >= 1) & (trials["steps"] <= 500)).all()
    assert (trials.loc[trials.outcome == "timeout", "steps"] == 500).all()
    goal = trials[trials.outcome == "goal"]
    assert (goal["return"] == 200).all() and (goal["final_distance"] < 0.25 + 0.05).all()
    if len(goal):
        assert s["mean_steps_to_goal"] == pytest.approx(goal["steps"].mean())
    # path length = sum of the recorded steps' displacements; every step moves at most 0.15 m/s * 0.2 s
    assert (trials["path_length"] <= trials["steps"] * 0.15 * 0.2 + 1e-6).all()


def _save_checkpoint(agent_cfg_pair, run_dir):
    from omegaconf import OmegaConf

    from nav.checkpoint import FORMAT, atomic_save

    ag, cfg = agent_cfg_pair
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    atomic_save(
        {"format": FORMAT, "agent": cfg.agent.name, "algo": cfg.agent.algo, "scenario": "s1",
         "cfg": OmegaConf.to_container(cfg, resolve=True), "frames": 0, "state": {"loss": ag.loss_module.state_dict()}},
        run_dir / "checkpoints" / "final.pt",
    )


def test_missing_and_corrupt_checkpoints_give_clear_errors(tmp_path):
    from nav.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="does not exist"):
        load_eval_policy(tmp_path / "nope.pt")
    with pytest.raises(CheckpointError, match="no checkpoints/final.pt"):
        load_eval_policy(tmp_path)
    bad = tmp_path / "run" / "checkpoints" / "final.pt"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"this is not a torch file")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_eval_policy(tmp_path / "run")


def test_a_policy_snapshot_evaluates_as_its_run_under_its_own_label(agent, tmp_path):
    """eval_policies/best.pt (nav.checkpoint.EvalPolicyKeeper) loads the policy it kept, reports its training run
    as run_dir (the report's identity), and its default output label says it is not the run's final policy."""
    from omegaconf import OmegaConf

    from nav.checkpoint import EvalPolicyKeeper
    from nav.evaluation.cli import _ckpt_label

    ag, cfg = agent
    header = {"agent": cfg.agent.name, "algo": cfg.agent.algo, "scenario": "s1",
              "cfg": OmegaConf.to_container(cfg, resolve=True)}
    state = {k: torch.full_like(v, 0.01) for k, v in ag.policy_eval.state_dict().items()}
    EvalPolicyKeeper(tmp_path / "seed1", "best", header)({"frames": 9, "summary": {"success": 5.0},
                                                           "policy_state": state})
    best = tmp_path / "seed1" / "eval_policies" / "best.pt"
    policy, _, meta = load_eval_policy(best)
    assert meta["run_dir"] == str(tmp_path / "seed1") and meta["checkpoint"] == str(best)
    assert all(torch.equal(v, state[k]) for k, v in policy.state_dict().items())
    assert _ckpt_label(best) == "seed1_best" and _ckpt_label(tmp_path / "seed1" / "checkpoints" / "final.pt") == "seed1"


def _rerun_cmd():
    exe = shutil.which("rerun")
    return [exe] if exe else [sys.executable, "-m", "rerun"]


@pytest.fixture(scope="module")
def cli_run(agent, tmp_path_factory):
    """python -m nav.evaluate checkpoint=<run dir> on another scenario than training, through the CLI."""
    tmp = tmp_path_factory.mktemp("cli")
    _save_checkpoint(agent, tmp / "run")
    out = tmp / "eval"
    proc = subprocess.run(
        [sys.executable, "-m", "nav.evaluate", f"checkpoint={tmp / 'run'}", "scenario=s2", "eval.trials_per_target=2",
         f"out_dir={out}", "seed=3"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc.stdout


def test_cli_checkpoint_matches_live_agent(agent, cli_run):
    out, stdout = cli_run
    last = json.loads(stdout.strip().splitlines()[-1])
    ag, cfg = agent
    from nav.envs.knobs import env_knobs

    # the CLI evaluates a checkpoint with its training run's knobs (lidar noise included)
    live, s_live = evaluate_policy(ag.policy_eval, "s2", trials_per_target=2, seed=3, **env_knobs(cfg))
    assert last["env"] == s_live["env"] and last["env"]["range_noise_std"] == cfg.env.range_noise_std
    assert last["trials"] == 8 and last["scenario"] == "s2" and last["train_scenario"] == "s1"
    assert last["approach"] == "ddpg" and last["checkpoint"].endswith("final.pt")
    assert last["success"] == s_live["success"] and last["collision"] == s_live["collision"]
    written = pd.read_csv(out / "trials.csv")
    np.testing.assert_allclose(written["path_length"], live["path_length"], rtol=1e-6)
    assert (written["outcome"] == live["outcome"]).all()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] == last["success"]
    with np.load(out / "trajectories.npz") as z:
        assert z["poses"].shape[0] == 8 and "obstacle_kind" in z.files


def test_rrd_verifies_and_has_entities(cli_run):
    out, _ = cli_run
    rrd = out / "eval.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 0
    v = subprocess.run([*_rerun_cmd(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stderr
    p = subprocess.run([*_rerun_cmd(), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    entities = {line.split(" - ")[1].strip() for line in p.stdout.splitlines() if line.startswith("Chunk(") and " - " in line}
    for e in ("/world/arena/wall_north", "/world/arena/cylinder_0", "/world/targets", "/world/start"):
        assert e in entities, (e, sorted(entities)[:20])
    for i in range(8):
        for leaf in ("robot", "path", "outcome"):
            assert f"/world/trials/{i}/{leaf}" in entities
    # lidar rays for the first trial of each target (record_lidar=per_target)
    assert {f"/world/trials/{i}/lidar" for i in (0, 2, 4, 6)} <= entities
    assert "/world/trials/1/lidar" not in entities


def test_python_m_rerun_verify_works_too(cli_run):
    out, _ = cli_run
    v = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(out / "eval.rrd")], capture_output=True, text=True,
                       timeout=120)
    assert v.returncode == 0, v.stderr


def test_cli_rejects_unknown_agent_without_checkpoint(tmp_path):
    from omegaconf import OmegaConf

    from nav.evaluation.cli import CONFIG_FILE, run

    cfg = OmegaConf.merge(OmegaConf.load(CONFIG_FILE), {"agent": "ddpg", "out_dir": str(tmp_path)})
    cfg.pop("hydra")
    with pytest.raises(ValueError, match="only agent=bba runs without a checkpoint"):
        run(cfg)


def test_user_mjcf_path_works():
    trials, s = evaluate_policy("bba", str(ROOT / "mjcf" / "s1.xml"), trials_per_target=1, seed=0)
    assert s["scenario_path"].endswith("s1.xml") and s["success"] == 100.0 and len(trials) == 4


@pytest.mark.parametrize(("override", "line"), [
    ("eval.trialz=1", "Could not override 'eval.trialz': Key 'trialz' is not in struct"),
    ("eval.trials_per_target=x=", "Error parsing override 'eval.trials_per_target=x='")])
def test_cli_unknown_key_or_bad_override_is_one_line_and_exit_2(tmp_path, override, line):
    out = subprocess.run([sys.executable, "-m", "nav.evaluate", "agent=bba", override, f"out_dir={tmp_path / 'ev'}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip() == f"nav.evaluate: error: {line}"
    assert not (tmp_path / "ev").exists()
