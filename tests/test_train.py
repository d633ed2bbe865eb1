"""End-to-end training: every learned agent on s1 with a tiny budget, resume, determinism, bad overrides.

These start real collector worker processes (forked from a forkserver), so each run costs a second or two of start-up.
"""

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from nav.checkpoint import load_checkpoint, load_policy
from nav.logging import METRIC_COLUMNS
from nav.train import train

ROOT = Path(__file__).resolve().parents[1]
AGENTS = ["ddpg", "sac", "pddrl", "pdsrl", "ddpg_p", "sac_p", "pddrl_p", "pdsrl_p"]
TINY = [
    "scenario=s1", "device=cpu", "logger=none", "progress=false",
    "collector.total_frames=300", "collector.frames_per_batch=100", "collector.num_workers=2",
    "collector.envs_per_worker=2", "collector.init_random_frames=100",
    "optim.batch_size=32", "optim.utd_ratio=0.5", "replay.size=2000", "agent.hidden=[32,32]",
    "env.max_steps=40", "eval.every_frames=200", "eval.trials_per_target=1", "eval.final_trials_per_target=1",
    "checkpoint.every_frames=200", "log_every_frames=100",
    "collector.learner_threads=1",  # fixed: the auto thread count follows the machine's load, and sums with it
    "optim.compile=false",  # compiling costs seconds per process; tests/test_precision.py covers it
]


def make_cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("train", overrides=[*TINY, *overrides])


def read_metrics(run_dir):
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("agent", AGENTS)
def test_every_agent_trains_on_s1(agent, tmp_path):
    cfg = make_cfg(f"agent={agent}")
    assert cfg.replay.prioritized == agent.endswith("_p")
    torch.manual_seed(0)
    summary = train(cfg, tmp_path)
    assert summary["frames"] == 300 and summary["updates"] > 0
    rows = read_metrics(tmp_path)
    assert list(rows[0].keys()) == list(METRIC_COLUMNS)
    assert [int(r["frames"]) for r in rows] == [100, 200, 300]
    trained = [r for r in rows if r["loss_value"]]
    assert trained and all(float(r["loss_value"]) == float(r["loss_value"]) for r in trained)
    assert all(0.0 <= float(r["actor_saturation"]) <= 1.0 for r in trained)
    assert all(float(r["q_spread"]) > 0.0 for r in trained) and summary["critic_dead_at"] is None
    if agent.endswith("_p"):
        assert float(trained[-1]["beta"]) > 0.4  # annealed towards 1
    # the checkpoint loads into an evaluation policy whose weights moved away from a fresh agent's
    ckpt = load_checkpoint(tmp_path)
    assert ckpt["agent"] == agent and ckpt["frames"] == 300
    policy, _ = load_policy(tmp_path)
    from torchrl.data import Bounded

    from nav.agents import make_agent

    torch.manual_seed(0)
    fresh = make_agent(cfg, Bounded(-1.0, 1.0, shape=(2,))).policy_eval
    moved = [not torch.equal(a, b) for a, b in zip(policy.parameters(), fresh.parameters(), strict=True)]
    assert any(moved)
    assert (tmp_path / "eval_final" / "summary.json").is_file()
    assert (tmp_path / "summary.json").is_file()
    # the SAC family's final policy is also evaluated with sampled actions (eval_final_sample/), marked as such
    sample = tmp_path / "eval_final_sample" / "summary.json"
    assert sample.is_file() == (cfg.agent.algo in ("sac", "pdsrl"))
    if sample.is_file():
        s = json.loads(sample.read_text())
        assert s["action"] == "sample" and s["trials"] == 4 and s["seed"] == cfg.seed
        assert summary["final_eval_sample"] == {k: s[k] for k in ("success", "collision", "timeout")}
    else:
        assert "final_eval_sample" not in summary


def test_a_critic_that_stops_depending_on_its_input_is_reported_once(tmp_path, monkeypatch, capsys):
    """q_spread 0 (nav.agents.critic_spread: a layer of dead ReLUs) warns once, at the first such log row, and the
    run's summary.json names that frame."""
    import nav.learner

    monkeypatch.setattr(nav.learner, "critic_spread", lambda agent, batch: 0.0)
    summary = train(make_cfg("agent=ddpg"), tmp_path)
    trained = [r for r in read_metrics(tmp_path) if r["loss_value"]]
    assert len(trained) >= 2 and all(float(r["q_spread"]) == 0.0 for r in trained)
    assert summary["critic_dead_at"] == int(trained[0]["frames"])
    assert json.loads((tmp_path / "summary.json").read_text())["critic_dead_at"] == summary["critic_dead_at"]
    assert capsys.readouterr().err.count("q_spread 0") == 1


def test_resume_continues_the_same_run(tmp_path):
    first = train(make_cfg("agent=sac", "eval.keep_policies=all"), tmp_path)
    ck1 = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    step1 = max(s["step"].item() for s in ck1["state"]["optim"]["actor"]["state"].values())
    assert ck1["replay"] is not None and ck1["frames"] == 300
    twin = tmp_path.parent / f"{tmp_path.name}_twin"  # the same checkpoint, resumed a second time
    shutil.copytree(tmp_path, twin)
    second = train(make_cfg("agent=sac", "collector.total_frames=600", "eval.keep_policies=all", f"resume={tmp_path}"),
                   tmp_path / "ignored")
    assert second["frames"] == 600 and second["updates"] > first["updates"]
    ck2 = load_checkpoint(tmp_path / "checkpoints" / "final.pt")
    step2 = max(s["step"].item() for s in ck2["state"]["optim"]["actor"]["state"].values())
    assert step2 == second["updates"] > step1 == first["updates"]  # Adam continued, not restarted
    assert [int(r["frames"]) for r in read_metrics(tmp_path)] == [100, 200, 300, 400, 500, 600]
    assert not (tmp_path / "ignored").exists()
    # a resume is deterministic: the twin continues exactly as the run did (workers seeded seed + frames, RNG,
    # replay and optimiser restored); PDSRL S3 seed 1 (FINDINGS) relies on it
    train(make_cfg("agent=sac", "collector.total_frames=600", "logger=none", f"resume={twin}"), twin / "ignored")
    keys = ["frames", "updates", "episodes", "episode_reward_ma", "loss_actor", "loss_value", "alpha", "q_mean"]
    assert [[r[k] for k in keys] for r in read_metrics(twin)] == [[r[k] for k in keys] for r in read_metrics(tmp_path)]
    # a checkpoint of another agent is refused, naming it
    with pytest.raises(ValueError, match="agent='sac'"):
        train(make_cfg("agent=ddpg", "collector.total_frames=900", f"resume={tmp_path}"), tmp_path / "x")
    _check_eval_policies(tmp_path, ck2)


def _check_eval_policies(run, final):
    """eval.keep_policies=all across a resume: one snapshot per periodic evaluation (200, 400, 600 frames), each
    the weights that evaluation tested (re-evaluating it gives the logged result; the last, taken after the last
    update, equals final.pt's policy), best.pt the highest success (the later on a tie); none can be resumed."""
    from nav.checkpoint import check_compatible
    from nav.envs.knobs import env_knobs
    from nav.evaluation.protocol import evaluate_policy

    snaps = {int(p.stem.split("_")[1]): p for p in (run / "eval_policies").glob("frames_*.pt")}
    assert sorted(snaps) == [200, 400, 600]
    rows = {int(r["eval_frames"]): float(r["eval_success"]) for r in read_metrics(run) if r["eval_frames"]}
    assert set(rows) <= set(snaps) and {200, 600} <= set(rows)  # each run's last evaluation is in its last row
    assert int(read_metrics(run)[-1]["eval_frames"]) == 600
    with open(run / "evals.csv", newline="") as f:  # every evaluation exactly once across the resume, as tested
        evals = {int(r["eval_frames"]): (float(r["eval_success"]), int(r["eval_trials"])) for r in csv.DictReader(f)}
    assert evals == {f: (load_checkpoint(p)["eval"]["success"], 4) for f, p in snaps.items()}
    assert all(evals[f][0] == v for f, v in rows.items())  # metrics.csv's rows repeat them
    last = load_checkpoint(snaps[600])
    assert last["kind"] == "policy" and last["frames"] == 600 and "loss" not in last["state"]
    final_policy, cfg = load_policy(final["path"])
    snap_policy, _ = load_policy(snaps[600])
    early_policy, _ = load_policy(snaps[200])
    same = [torch.equal(a, b) for a, b in zip(snap_policy.parameters(), final_policy.parameters(), strict=True)]
    moved = [not torch.equal(a, b) for a, b in zip(early_policy.parameters(), final_policy.parameters(), strict=True)]
    assert all(same) and any(moved)
    _, again = evaluate_policy(early_policy, "s1", trials_per_target=1, seed=int(cfg.seed), **env_knobs(cfg))
    kept = load_checkpoint(snaps[200])["eval"]
    assert (again["success"], again["timeout"], again["mean_return"]) == (
        kept["success"], kept["timeout"], kept["mean_return"])
    successes = {f: load_checkpoint(p)["eval"]["success"] for f, p in snaps.items()}
    best = load_checkpoint(run / "eval_policies" / "best.pt")
    assert best["eval"]["success"] == max(successes.values())
    assert best["frames"] == max(f for f, v in successes.items() if v == max(successes.values()))
    with pytest.raises(ValueError, match="evaluation snapshot"):
        check_compatible(best, cfg)


def test_same_seed_same_metrics_with_one_worker(tmp_path):
    """The same seed twice gives the same run, whether its worker forks from the forkserver or is spawned."""
    over = ["agent=pdsrl", "collector.num_workers=1", "eval.every_frames=0", "seed=3"]
    runs = []
    for i, method in enumerate(["forkserver", "spawn"]):
        train(make_cfg(*over, f"collector.start_method={method}"), tmp_path / str(i))
        runs.append(read_metrics(tmp_path / str(i)))
    keys = ["frames", "updates", "episodes", "episode_reward_ma", "loss_actor", "loss_value", "alpha"]
    assert [[r[k] for k in keys] for r in runs[0]] == [[r[k] for k in keys] for r in runs[1]]
    assert runs[0][-1]["loss_value"]  # updates happened, so the comparison covers learning


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "nav.train", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize(("override", "line"), [
    ("agent=nope", "agent=nope is not one of ddpg, ddpg_p, pddrl, pddrl_p, pdsrl, pdsrl_p, sac, sac_p"),
    ("env=nope", "env=nope is not one of authors, paper"),
    ("scenario=s9", "scenario=s9 is not one of extra, s1, s2, s3, s4"),
    ("optim.lrr=1", "Could not override 'optim.lrr': Key 'lrr' is not in struct")])
def test_unknown_group_option_or_key_is_one_line_and_exit_2(override, line):
    out = run_cli(override)
    assert out.returncode == 2
    assert out.stderr.strip() == f"nav.train: error: {line}"


@pytest.mark.parametrize("override", ["agent=pdsrl_p replay=uniform", "agent=pdsrl replay=prioritized",
                                      "agent=sac replay.prioritized=true"])
def test_the_agent_owns_the_replay_choice(tmp_path, override):
    out = run_cli(*override.split(), f"hydra.run.dir={tmp_path / 'run'}", "logger=none")
    assert out.returncode == 2
    assert "replay" in out.stderr and "use agent=" in out.stderr
    assert not (tmp_path / "run").exists()  # a refused run leaves nothing behind


@pytest.mark.parametrize(("override", "names"), [("replay.size=-1", ("replay.size", "-1")),
                                                 ("env.after_goal=elsewhere", ("env.after_goal", "elsewhere")),
                                                 ("eval.keep_policies=some", ("eval.keep_policies", "some"))])
def test_bad_value_is_named(tmp_path, override, names):
    out = run_cli(override, f"hydra.run.dir={tmp_path / 'run'}", "logger=none")
    assert out.returncode == 2
    assert all(n in out.stderr for n in names)
    assert not (tmp_path / "run").exists()  # Hydra made the run dir; the refused run removed it


def test_setup_authors_trains_and_evaluates_both_actors_and_the_best_snapshot(tmp_path, capsys):
    """setup=authors end to end on a tiny budget: the clip action map's box, the target actor as Table I's number,
    the online actor and the best periodic snapshot beside it, each with its own eval dir and summary key; the
    first line names the setup."""
    summary = train(make_cfg("setup=authors", "agent=pdsrl_p", "collector.total_frames=400", "eval.every_frames=100",
                             "progress=true"), tmp_path)
    assert "[nav.train] pdsrl_p on s1 (setup=authors), seed 0: 400 frames" in capsys.readouterr().out
    assert summary["eval_actor"] == "target"
    assert {"final_eval", "final_eval_online", "final_eval_best", "final_eval_sample"} <= set(summary)
    meta = {d: json.loads((tmp_path / d / "summary.json").read_text()) for d in ("eval_final", "eval_final_online",
                                                                                 "eval_final_best")}
    assert (meta["eval_final"]["actor"], meta["eval_final_online"]["actor"]) == ("target", "online")
    assert meta["eval_final"]["setup"] == "authors"
    assert 0 < meta["eval_final_best"]["snapshot_frames"] <= 400
    assert meta["eval_final"]["env"]["action_map"] == "clip"
