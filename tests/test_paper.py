"""nav.paper: the sweep's order, its idempotence, a budget that stops runs with checkpoints, and the results
export that nav.report reads."""

from __future__ import annotations

import json

from test_train import TINY

from nav import paper
from nav.checkpoint import load_checkpoint


def test_plan_runs_seed0_of_every_cell_first_headline_first():
    cells = paper.plan(["sac", "pdsrl_p", "ddpg"], ["s2", "s1"], [1, 0])
    assert [c.seed for c in cells] == [0] * 6 + [1] * 6
    assert [(c.approach, c.scenario) for c in cells[:6]] == [
        ("pdsrl_p", "s1"), ("pdsrl_p", "s2"), ("ddpg", "s1"), ("ddpg", "s2"), ("sac", "s1"), ("sac", "s2")]


def test_run_state(tmp_path):
    run = tmp_path / "r"
    assert paper.run_state(run) == "new"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"x")
    assert paper.run_state(run) == "resume"
    (run / "crashed.json").write_text("{}")
    assert paper.run_state(run) == "crashed" and paper.run_state(run, retry_crashed=True) == "resume"
    (run / "summary.json").write_text("{}")
    assert paper.run_state(run) == "done"


def _args(out, *extra):
    train = [a for a in TINY if not a.startswith("scenario=")] + ["agent.hidden=[16,16]", "collector.num_workers=1"]
    return ["--out", str(out / "sweep"), "--results", str(out / "results"), "--quick", "--approaches", "ddpg",
            "--scenarios", "s1", "--seeds", "0", "--jobs", "1", "--threads", "1",
            *[f"--train-arg={a}" for a in train], *extra]


def test_sweep_stops_at_budget_resumes_and_skips_done(tmp_path, monkeypatch):
    monkeypatch.setattr(paper, "START_MARGIN_S", 0.0)
    run = tmp_path / "sweep" / "train" / "ddpg" / "s1" / "seed0"
    # 1. a budget far shorter than the run: it is stopped by SIGTERM and leaves a resumable checkpoint
    # nothing has finished, so there are no results and no report yet: that is not a failure
    assert paper.main(_args(tmp_path, "--train-arg=collector.total_frames=200000", "--budget-hours", str(25 / 3600))) == 0
    assert paper.run_state(run) == "resume", (run / "train.log").read_text()[-3000:]
    assert not (tmp_path / "results" / "report").exists()
    stopped_at = load_checkpoint(run / "checkpoints" / "last.pt")["frames"]
    assert stopped_at > 0
    # 2. no budget: the run resumes from its checkpoint to the end, then evaluations, export and report follow
    assert paper.main(_args(tmp_path, "--train-arg=collector.total_frames=" + str(stopped_at + 400))) == 0
    assert paper.run_state(run) == "done"
    assert "resume=" in (run / "train.log").read_text()
    res = tmp_path / "results"
    summary = json.loads((res / "train" / "ddpg" / "s1" / "seed0" / "summary.json").read_text())
    assert summary["frames"] == stopped_at + 400
    for f in ("metrics.csv", "config.yaml", "eval_final/trials.csv", "export/actor.ts"):
        assert (res / "train" / "ddpg" / "s1" / "seed0" / f).is_file(), f
    assert not list(res.rglob("*.pt")), "no checkpoints or replay in the results"
    assert (res / "eval" / "bba" / "extra" / "seed0" / "summary.json").is_file()
    assert (res / "report" / "table1.md").is_file()
    # 3. again: everything is done, nothing is trained
    mtime = (run / "summary.json").stat().st_mtime
    assert paper.main(_args(tmp_path)) == 0
    assert (run / "summary.json").stat().st_mtime == mtime


def test_crashed_run_is_recorded_not_retried(tmp_path):
    rc = paper.main(_args(tmp_path, "--train-arg=optim.batch_size=abc"))
    run = tmp_path / "sweep" / "train" / "ddpg" / "s1" / "seed0"
    assert rc == 1 and paper.run_state(run) == "crashed"
    assert "optim.batch_size" in json.loads((run / "crashed.json").read_text())["log_tail"]
    assert (tmp_path / "results" / "train" / "ddpg" / "s1" / "seed0" / "crashed.json").is_file()


def test_dry_run_commands_compose_with_the_configs(tmp_path, capsys):
    """--dry-run prints the whole sweep; every override of a training / evaluation command exists in the real
    configs (train.yaml's groups, evaluate.yaml)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from nav.evaluate import CONFIG_FILE
    from nav.resources import config_dir

    assert paper.main(["--dry-run", "--out", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    train = [ln for ln in lines if " nav.train " in ln]
    evals = [ln for ln in lines if " nav.evaluate " in ln]
    assert len(train) == 8 * 4 * 3 and all(ln.startswith("[new]") for ln in train)
    assert len(evals) == 8 * 3 * len(paper.TABLE2_TRIALS) + 5 * 3  # Table II (S3 models on extra) + BBA
    assert f"hydra.run.dir={tmp_path}/train/pdsrl_p/s3/seed2" in " ".join(train)
    cell = paper.Cell("sac_p", "s2", 0)
    cmd = paper.train_command(cell, tmp_path, resume=True, threads=1, quick=True)
    overrides = [a for a in cmd[3:] if not a.startswith(("hydra.", "resume="))]
    with initialize_config_dir(str(config_dir()), version_base=None):
        cfg = compose("train", overrides=overrides)
    assert cfg.agent.name == "sac_p" and cfg.replay.prioritized and int(cfg.collector.total_frames) == 2000
    assert f"resume={cell.run_dir(tmp_path)}" in cmd
    base = OmegaConf.load(CONFIG_FILE)
    for cmd, _, _ in paper.eval_steps(tmp_path, ["sac_p"], [0], ["s3"]):
        for a in cmd[3:]:
            assert OmegaConf.select(base, a.split("=", 1)[0], default="MISSING") != "MISSING", a
