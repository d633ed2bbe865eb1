"""nav.paper: the sweep's order, its idempotence, a budget that stops runs with checkpoints, and the results
export that nav.report reads."""

from __future__ import annotations

import json

import pytest
from test_train import TINY

from nav.checkpoint import load_checkpoint
from nav.sweep import paper


def test_plan_runs_seed0_of_every_cell_first_headline_first():
    cells = paper.plan(["sac", "pdsrl_p", "ddpg"], ["s2", "s1"], [1, 0])
    assert [c.seed for c in cells] == [0] * 6 + [1] * 6
    assert [(c.approach, c.scenario) for c in cells[:6]] == [
        ("pdsrl_p", "s1"), ("pdsrl_p", "s2"), ("ddpg", "s1"), ("ddpg", "s2"), ("sac", "s1"), ("sac", "s2")]


def test_plan_runs_the_p_variants_other_seeds_before_the_rest():
    """The minimum for Table I is seed 0 everywhere and 3 seeds of the P-variants: those come before sac seed 1."""
    cells = paper.plan(["sac", "sac_p"], ["s2"], [0, 1, 2])
    assert [(c.approach, c.seed) for c in cells] == [
        ("sac_p", 0), ("sac", 0), ("sac_p", 1), ("sac_p", 2), ("sac", 1), ("sac", 2)]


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


def test_sweep_stops_at_budget_resumes_on_another_machine_and_skips_done(tmp_path, monkeypatch):
    """The sweep directory is deleted between invocations, as a new machine would lose it: the stopped run comes
    back from --stash and resumes, and a finished run comes back from the results and is not trained again."""
    import shutil

    monkeypatch.setattr(paper, "START_MARGIN_S", 0.0)
    sweep, stash = tmp_path / "sweep", tmp_path / "inflight"
    run = sweep / "train" / "ddpg" / "s1" / "seed0"
    # 1. a budget far shorter than the run: it is stopped by SIGTERM and leaves a resumable checkpoint, packed
    # nothing has finished, so there are no results and no report yet: that is not a failure.
    # The sweep's clock jumps past its 1 h budget once the run has logged its first metrics row: a fixed budget in
    # seconds would race the run's start-up (a loaded machine took over 25 s to import and build, and SIGTERM then
    # came before anything existed to checkpoint)
    import time as real_time

    t0 = real_time.time()

    class Clock:
        def __getattr__(self, name):  # sleep, monotonic, strftime: the real ones
            return getattr(real_time, name)

        @staticmethod
        def time():
            rows = (run / "metrics.csv").read_text().count("\n") if (run / "metrics.csv").is_file() else 0
            started = rows >= 2 or real_time.time() - t0 > 600  # never longer than 10 min, whatever happens
            return real_time.time() + (7200.0 if started else 0.0)

    monkeypatch.setattr(paper, "time", Clock())
    assert paper.main(_args(tmp_path, "--train-arg=collector.total_frames=200000", "--budget-hours", "1",
                            "--stash", str(stash), "--stash-min-fraction", "0")) == 0
    monkeypatch.setattr(paper, "time", real_time)
    assert paper.run_state(run) == "resume", (run / "train.log").read_text()[-3000:]
    assert not (tmp_path / "results" / "report").exists()
    stopped_at = load_checkpoint(run / "checkpoints" / "last.pt")["frames"]
    assert stopped_at > 0
    packed = stash / "ddpg" / "s1" / "seed0"
    assert (packed / "last.pt.xz").is_file() and (packed / "metrics.csv").is_file()
    assert not (packed / "checkpoints").exists()
    # 2. a new machine (no sweep dir), no budget: the run is restored, resumes from its checkpoint to the end, then
    # evaluations, export and report follow, and the finished run's pack is dropped
    shutil.rmtree(sweep)
    assert paper.main(_args(tmp_path, "--train-arg=collector.total_frames=" + str(stopped_at + 400),
                            "--stash", str(stash))) == 0
    assert paper.run_state(run) == "done"
    assert "resume=" in (run / "train.log").read_text()
    assert not packed.exists() and not (stash / "ddpg").exists()  # nor the folders that held it
    res = tmp_path / "results"
    summary = json.loads((res / "train" / "ddpg" / "s1" / "seed0" / "summary.json").read_text())
    assert summary["frames"] == stopped_at + 400
    rows = (res / "train" / "ddpg" / "s1" / "seed0" / "metrics.csv").read_text().splitlines()[1:]
    assert int(float(rows[0].split(",")[0])) < stopped_at  # the metrics before the stop came back with the run
    for f in ("metrics.csv", "config.yaml", "eval_final/trials.csv", "export/actor.ts"):
        assert (res / "train" / "ddpg" / "s1" / "seed0" / f).is_file(), f
    assert not list(res.rglob("*.pt")), "no checkpoints or replay in the results"
    assert (res / "eval" / "bba" / "extra" / "seed0" / "summary.json").is_file()
    assert (res / "report" / "table1.md").is_file()
    # 3. again on yet another machine: everything is done (taken from the results), nothing is trained
    shutil.rmtree(sweep)
    assert paper.main(_args(tmp_path, "--stash", str(stash))) == 0
    assert paper.run_state(run) == "done" and not (run / "train.log").exists()
    assert json.loads((run / "summary.json").read_text())["frames"] == stopped_at + 400


def test_crashed_run_is_recorded_not_retried(tmp_path):
    rc = paper.main(_args(tmp_path, "--train-arg=optim.batch_size=abc", "--no-eval"))  # the evaluations: tested above
    run = tmp_path / "sweep" / "train" / "ddpg" / "s1" / "seed0"
    assert rc == 1 and paper.run_state(run) == "crashed"
    assert "optim.batch_size" in json.loads((run / "crashed.json").read_text())["log_tail"]
    assert (tmp_path / "results" / "train" / "ddpg" / "s1" / "seed0" / "crashed.json").is_file()


def test_table_one_runs_pin_the_paper_setup(tmp_path):
    """Table I is the paper setup's although training defaults to setup=authors_fixed; a train argument that names
    a setup (the setups' own trees, experiments/setup_study.py) replaces the pin."""
    from hydra import compose, initialize_config_dir

    from nav.resources import config_dir

    cell = paper.Cell("ddpg", "s2", 1)
    cmd = paper.train_command(cell, tmp_path, resume=False)
    assert cmd.count("setup=paper") == 1
    with initialize_config_dir(str(config_dir()), version_base=None):
        cfg = compose("train", overrides=[a for a in cmd[3:] if not a.startswith("hydra.")])
    assert cfg.setup.name == "paper" and cfg.env.goal_radius == 0.25 and int(cfg.collector.total_frames) == 200000
    cmd = paper.train_command(cell, tmp_path, resume=False, train_args=["setup=authors"])
    assert "setup=paper" not in cmd and cmd[-1] == "setup=authors"


def test_dry_run_commands_compose_with_the_configs(tmp_path, capsys):
    """--dry-run prints the whole sweep; every override of a training / evaluation command exists in the real
    configs (train.yaml's groups, evaluate.yaml)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from nav.evaluation.cli import CONFIG_FILE
    from nav.resources import config_dir

    assert paper.main(["--dry-run", "--out", str(tmp_path), "--results", str(tmp_path / "results")]) == 0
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


def test_a_finished_run_is_evaluated_at_once_even_when_the_budget_stops_the_sweep(tmp_path, monkeypatch):
    """Table II needs the S3 model, which only the sweep directory holds (a later machine lacks it): the run's
    evaluations run when it finishes, not at the end, which a budget stop skips."""
    import sys

    out = tmp_path / "sweep"
    fast, slow = paper.Cell("pdsrl_p", "s3", 0), paper.Cell("pddrl_p", "s3", 0)

    def fake_train(cell, out, **kw):  # the fast run finishes at once, the slow one outlives the budget
        run = cell.run_dir(out)
        code = (f"import pathlib, time; pathlib.Path({str(run / 'summary.json')!r}).write_text('{{}}')"
                if cell == fast else "import time; time.sleep(60)")
        return [sys.executable, "-c", code]

    calls = []
    monkeypatch.setattr(paper, "train_command", fake_train)
    monkeypatch.setattr(paper, "evaluate_all", lambda steps, jobs: calls.append([s[1].name for s in steps]) or [])
    monkeypatch.setattr(paper, "START_MARGIN_S", 0.0)
    evals = paper.eval_steps(out, ["pdsrl_p", "pddrl_p"], [0], ["s3"])
    import time

    finished = paper.train_all([fast, slow], out, jobs=2, threads=1, deadline=time.time() + 8, quick=False,
                               train_args=(), retry_crashed=False, evals=evals)
    assert finished["done"] == [fast] and finished["interrupted"] == [slow]
    assert calls == [["seed0_t3", "seed0_t25"]]  # the fast run's two Table II evaluations, nothing of the slow one


def test_grace_lets_a_run_its_pace_says_ends_soon_finish_and_stops_the_rest(tmp_path, monkeypatch):
    """--grace-minutes: at the deadline, the run 10 frames from its end goes on and finishes; the run far from
    its end is stopped then; a run whose pace promised an end it does not keep is stopped at deadline + grace."""
    import sys
    import time

    out = tmp_path / "sweep"
    near, liar, far = paper.Cell("pdsrl_p", "s2", 0), paper.Cell("pdsrl_p", "s3", 0), paper.Cell("pdsrl_p", "s4", 0)
    for cell, frames in ((near, 199_990), (liar, 199_990), (far, 0)):
        cell.run_dir(out).mkdir(parents=True)
        (cell.run_dir(out) / "metrics.csv").write_text(f"frames,updates,sps\n{frames},0,10.0\n")

    def fake_train(cell, out, **kw):  # each writes the time it got SIGTERM; near ends 4 s after the deadline
        run = cell.run_dir(out)
        code = (f"import pathlib, signal, sys, time\n"
                f"signal.signal(signal.SIGTERM, lambda *a: (pathlib.Path({str(run / 'term')!r})"
                f".write_text(repr(time.time())), sys.exit(143)))\n"
                + (f"time.sleep(6); pathlib.Path({str(run / 'summary.json')!r}).write_text('{{}}')"
                   if cell == near else "time.sleep(60)"))
        return [sys.executable, "-c", code]

    monkeypatch.setattr(paper, "train_command", fake_train)
    monkeypatch.setattr(paper, "START_MARGIN_S", 0.0)
    monkeypatch.setattr(paper, "FINISH_S", 0.0)
    deadline, grace = time.time() + 2, 10.0
    finished = paper.train_all([near, liar, far], out, jobs=3, threads=1, deadline=deadline, quick=False,
                               train_args=(), retry_crashed=False, grace_s=grace)
    assert finished["done"] == [near] and sorted(finished["interrupted"], key=str) == sorted([liar, far], key=str)
    assert not (near.run_dir(out) / "term").exists()
    t_far, t_liar = (float((c.run_dir(out) / "term").read_text()) for c in (far, liar))
    assert deadline <= t_far < deadline + grace / 2 and t_liar >= deadline + grace


def test_an_adopted_run_exports_to_other_results_without_its_checkpoint(tmp_path):
    """A finished run taken back from results (no checkpoint) keeps its exported actor when the sweep exports to
    another results dir: it is copied, not re-exported from a checkpoint the run no longer has."""
    src = tmp_path / "results_a" / "train" / "ddpg" / "s1" / "seed0"
    (src / "export").mkdir(parents=True)
    (src / "summary.json").write_text('{"frames": 10}')
    (src / "metrics.csv").write_text("frames\n10\n")
    (src / "export" / "actor.ts").write_bytes(b"ts")
    out = tmp_path / "sweep"
    assert paper.adopt_results(out, tmp_path / "results_a") == 1
    assert paper.export_results(out, tmp_path / "results_b") == 1
    dst = tmp_path / "results_b" / "train" / "ddpg" / "s1" / "seed0"
    assert (dst / "export" / "actor.ts").read_bytes() == b"ts" and (dst / "summary.json").is_file()
    assert not (out / "train" / "ddpg" / "s1" / "seed0" / "export.log").exists()  # no export was attempted


def test_a_run_another_sweep_took_since_the_plan_is_skipped(tmp_path, monkeypatch):
    """Two sweeps on one --out: one reaches a run that the other started after the first had planned it. It used
    to start it as "new"; nav.train refused it (the lock) and the sweep wrote crashed.json into a run that went on
    training. The state is checked again before each start."""
    from nav.train import RunLock

    out = tmp_path / "sweep"
    cell = paper.Cell("ddpg", "s1", 0)
    run = cell.run_dir(out)
    started = []
    monkeypatch.setattr(paper.Jobs, "start", lambda self, c, cmd: started.append(c))
    real, plans = paper.run_state, iter(["new"])  # the plan saw it new; the check before the start sees the lock
    monkeypatch.setattr(paper, "run_state", lambda r, retry_crashed=False: next(plans, None) or real(r, retry_crashed))
    lock = RunLock(run)  # the other sweep's nav.train
    try:
        finished = paper.train_all([cell], out, jobs=1, threads=1, deadline=None, quick=True, train_args=(),
                                   retry_crashed=False)
    finally:
        lock.release()
    assert started == [] and finished["crashed"] == [] and not (run / "crashed.json").exists()


def test_a_start_refused_by_another_sweeps_lock_is_not_a_crash(tmp_path):
    """The same race inside the window between that check and nav.train taking the lock: the refusal (exit 2
    while another process holds the run's lock) is recorded as 'elsewhere'; the same exit without a holder is a
    crash with its crashed.json."""
    import sys
    import time

    from nav.train import RunLock

    out = tmp_path / "sweep"
    cell = paper.Cell("ddpg", "s1", 0)
    run = cell.run_dir(out)
    refused = [sys.executable, "-c", "raise SystemExit(2)"]

    def wait(pool):
        t0 = time.monotonic()
        while pool.running and time.monotonic() - t0 < 60:
            pool.poll()
            time.sleep(0.05)

    pool = paper.Jobs(out, 1, None)
    lock = RunLock(run)
    try:
        pool.start(cell, refused)
        wait(pool)
    finally:
        lock.release()
    assert pool.finished["elsewhere"] == [cell] and pool.finished["crashed"] == []
    assert not (run / "crashed.json").exists()
    pool.start(cell, refused)
    wait(pool)
    assert pool.finished["crashed"] == [cell] and json.loads((run / "crashed.json").read_text())["exit_code"] == 2


def test_the_stopped_runs_are_packed_before_the_report(tmp_path, monkeypatch):
    """A machine shut down during the report (minutes, regenerated from results/ at any time) must not lose the
    stopped runs: the packs come first (a sweep lost two runs' checkpoints to the opposite order and an emptied
    stash)."""
    events = []
    monkeypatch.setattr(paper, "update_stash", lambda *a, **k: events.append("stash") or (0, 0))

    def report(cmd, *a, **k):
        if "nav.report" not in cmd:
            return 1  # the BBA evaluations --skip-train would run: failed, nothing trained
        events.append("report")
        raise KeyboardInterrupt  # the machine goes away during the report

    monkeypatch.setattr(paper.subprocess, "call", report)
    (tmp_path / "results").mkdir()
    with pytest.raises(KeyboardInterrupt):
        paper.main(_args(tmp_path, "--skip-train", "--stash", str(tmp_path / "inflight")))
    assert events == ["stash", "report"]


def test_seconds_to_finish_reads_frames_and_pace_from_one_row(tmp_path, monkeypatch):
    """The pace estimate at the deadline: (budget - frames) / sps of the last row, plus FINISH_S; a row still being
    written (no sps yet) or no row at all gives infinity (such a run is stopped, not let finish), and a run past its
    budget needs only FINISH_S."""
    monkeypatch.setattr(paper, "FINISH_S", 7.0)
    run = tmp_path / "run"
    assert paper.seconds_to_finish(run, 1000) == float("inf") and paper.frames_left(run, 1000) == 1000
    run.mkdir()
    (run / "metrics.csv").write_text("frames,updates,sps\n100,0,5.0\n400,0,20.0\n")
    assert paper.frames_left(run, 1000) == 600
    assert paper.seconds_to_finish(run, 1000) == pytest.approx(600 / 20.0 + 7.0)
    (run / "metrics.csv").write_text("frames,updates,sps\n400,0,20.0\n600,0")  # the last row is half-written
    assert paper.frames_left(run, 1000) == 400 and paper.seconds_to_finish(run, 1000) == float("inf")
    (run / "metrics.csv").write_text("frames,updates,sps\n1200,0,20.0\n")
    assert paper.frames_left(run, 1000) == 0 and paper.seconds_to_finish(run, 1000) == pytest.approx(7.0)


def test_stash_packs_only_runs_far_enough_to_be_worth_resuming(tmp_path, monkeypatch):
    """A run stopped before --stash-min-fraction of its frames restarts on the next machine instead of adding a
    10-30 MB pack to the repository; one past it is packed; a finished run's pack is dropped."""
    import nav.sweep.stash

    packed = []
    monkeypatch.setattr(nav.sweep.stash, "stash_run", lambda run, dst: packed.append(run.parent.parent.name) or 7)
    out, stash = tmp_path / "sweep", tmp_path / "inflight"
    for approach, frames in (("ddpg", 1000), ("sac", 50000)):
        run = paper.Cell(approach, "s2", 0).run_dir(out)
        (run / "checkpoints").mkdir(parents=True)
        (run / "checkpoints" / "last.pt").write_bytes(b"x")
        (run / ".hydra").mkdir()
        (run / ".hydra" / "config.yaml").write_text("collector:\n  total_frames: 200000\n")
        (run / "metrics.csv").write_text(f"frames,updates\n400,0\n{frames},{frames}\n")
    done = paper.Cell("pddrl", "s2", 0)
    (done.run_dir(out)).mkdir(parents=True)
    (done.run_dir(out) / "summary.json").write_text("{}")
    old_pack = nav.sweep.stash.stash_dir(stash, done.run_dir(out), out)
    old_pack.mkdir(parents=True)
    cells = [paper.Cell("ddpg", "s2", 0), paper.Cell("sac", "s2", 0), done]
    assert paper.run_progress(cells[0].run_dir(out)) == pytest.approx(0.005)
    assert paper.update_stash(cells, out, stash, min_fraction=0.1) == (1, 7)
    assert packed == ["sac"] and not old_pack.exists()
    assert paper.update_stash(cells, out, stash, min_fraction=0.0) == (2, 14)


def test_two_sweeps_at_one_deadline_pack_each_stopped_run_once(tmp_path):
    """Two nav.paper invocations on one --out stop together and see the same stopped runs. A run whose lock another
    invocation holds (it packs it now) is skipped, and a run whose pack is newer than its checkpoint is not packed
    again; the real pack is whole (its small files and the checkpoint)."""
    import os

    import torch

    from nav.checkpoint import FORMAT, atomic_save
    from nav.run_control import RunLock
    from nav.sweep.stash import PACKED, stash_dir

    out, stash = tmp_path / "sweep", tmp_path / "inflight"
    cells = [paper.Cell("sac", "s2", 2), paper.Cell("sac", "s3", 2)]
    for c in cells:
        run = c.run_dir(out)
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "config.yaml").write_text("collector:\n  total_frames: 200000\n")
        (run / "metrics.csv").write_text("frames,updates\n400,0\n40000,40000\n")
        (run / "checkpoints").mkdir()
        ckpt = {"format": FORMAT, "agent": "sac", "frames": 40000, "state": {"loss": {"w": torch.arange(4.0)}}}
        atomic_save(ckpt, run / "checkpoints" / "last.pt")
    held = RunLock(cells[0].run_dir(out))  # the other invocation is packing S2
    try:
        assert paper.update_stash(cells, out, stash, min_fraction=0.1)[0] == 1
    finally:
        held.release()
    s2, s3 = (stash_dir(stash, c.run_dir(out), out) for c in cells)
    assert not s2.exists() and (s3 / PACKED).is_file() and (s3 / "metrics.csv").is_file()
    assert (s3 / ".hydra" / "config.yaml").is_file()
    # the second invocation, after the first: S3's pack is current, S2 is free now and packed
    assert paper.update_stash(cells, out, stash, min_fraction=0.1)[0] == 1 and (s2 / PACKED).is_file()
    assert paper.update_stash(cells, out, stash, min_fraction=0.1)[0] == 0
    last = cells[1].run_dir(out) / "checkpoints" / "last.pt"  # S3 trained on and stopped again: packed again
    os.utime(last, (last.stat().st_atime, (s3 / PACKED).stat().st_mtime + 5))
    assert paper.update_stash(cells, out, stash, min_fraction=0.1)[0] == 1
