"""nav.report on a small fake sweep built through the real writers (nav.evaluate.write_results and a
real BBA evaluation): table cells, CIs, paired comparisons, Table II and non-empty PNGs."""

import json
import pathlib

import numpy as np
import pandas as pd
import pytest

from nav.evaluate import evaluate_policy, make_trials_frame, summarize, write_results
from nav.report import main as report_main
from nav.report import make_report

CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "configs"
TARGETS = np.array([[-1.5, -1.5], [1.5, -1.5], [-1.5, 1.5], [1.5, 1.5]])


def fake_eval(root, approach, scenario, seed, outcomes, train_scenario=None, run_dir=None):
    """One evaluation dir with the given per-trial outcome codes (1 per target, 1 goal 2 collision 3 timeout)."""
    n = len(outcomes)
    ti = np.arange(n) % 4
    steps = np.full(n, 20)
    poses = np.full((n, 21, 3), np.nan)
    for i in range(n):
        poses[i, :, :2] = np.linspace([0.0, 0.0], TARGETS[ti[i]], 21)
        poses[i, :, 2] = 0.0
    trials = make_trials_frame(TARGETS, ti, outcomes, steps, np.full(n, 2.1), np.where(np.array(outcomes) == 1, 200, -20), poses[:, -1, :2])
    summary = summarize(trials)

    class Sc:  # the scenario fields write_results uses, taken from the real S1 geometry
        from nav.scenarios import load_scenario as _ls

        _s = _ls("s1")
        name, obstacles, targets, start_pose = scenario, _s.obstacles, TARGETS, (0.0, 0.0, 0.0)

    summary.update(approach=approach, agent=approach, scenario=scenario, seed=seed, train_scenario=train_scenario or scenario,
                   run_dir=str(run_dir) if run_dir else None)
    return write_results(root / "eval" / approach / scenario / f"seed{seed}", trials, summary, poses, Sc)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    # training runs: one with the lead's columns, one with only episode_reward (+ .hydra/config.yaml)
    r0 = root / "train" / "pdsrl_p" / "s1" / "seed0"
    r0.mkdir(parents=True)
    pd.DataFrame({"frames": [1000, 2000, 3000], "episode_reward_ma": [-20.0, 50.0, 180.0], "loss_actor": [1, 2, 3]}).to_csv(
        r0 / "metrics.csv", index=False
    )
    r1 = root / "train" / "pdsrl_p" / "s1" / "seed1"
    (r1 / ".hydra").mkdir(parents=True)
    pd.DataFrame({"frames": [1000, 2500], "episode_reward": [0.0, 200.0]}).to_csv(r1 / "metrics.csv", index=False)
    (r1 / ".hydra" / "config.yaml").write_text("agent:\n  name: pdsrl_p\nscenario:\n  name: s1\nseed: 1\n")

    fake_eval(root, "pdsrl_p", "s1", 0, [1, 1, 1, 2], run_dir=r0)  # 75 %
    fake_eval(root, "pdsrl_p", "s1", 1, [1, 1, 1, 1])  # 100 %
    fake_eval(root, "ddpg", "s1", 0, [1, 2, 1, 3])  # 50 %
    fake_eval(root, "ddpg", "s1", 1, [1, 2, 2, 1])  # 50 %
    fake_eval(root, "pddrl", "s1", 0, [1, 1, 1, 1])
    fake_eval(root, "pddrl", "s1", 1, [1, 1, 1, 1])
    fake_eval(root, "pdsrl_p", "extra", 0, [1, 1, 1, 2], train_scenario="s3")  # Table II: 75 / 25
    fake_eval(root, "pdsrl_p", "s2", 0, [1, 1, 1, 1], train_scenario="s1")  # cross-scenario: not in Table I
    # the BBA through the real evaluation
    evaluate_policy("bba", "s1", trials_per_target=1, seed=0, out_dir=root / "eval" / "bba" / "s1" / "seed0",
                    meta={"agent": "bba", "approach": "bba", "train_scenario": None})
    out = root / "report"
    written = make_report([root], out)
    return root, out, written


def test_table1_cells(sweep):
    _, out, _ = sweep
    wide = pd.read_csv(out / "table1.csv", index_col=0)
    assert list(wide.columns) == ["BBA", "DDPG", "SAC", "DDPG-P", "SAC-P", "PDDRL", "PDSRL", "PDDRL-P", "PDSRL-P"]
    assert list(wide.index) == ["s1", "s2", "s3", "s4"]
    assert wide.loc["s1", "PDSRL-P"] == pytest.approx(87.5)
    assert wide.loc["s1", "DDPG"] == pytest.approx(50.0)
    assert wide.loc["s1", "BBA"] == pytest.approx(100.0)
    assert np.isnan(wide.loc["s2", "PDSRL-P"])  # trained on S1, evaluated on S2: not a Table I cell
    md = (out / "table1.md").read_text()
    assert "87.5 [75.0, 100.0] (100)" in md  # ours with bootstrap CI, paper beside it
    assert "| S2 | – (62)" in md  # missing cell shows the paper value
    detail = pd.read_csv(out / "table1_detail.csv")
    row = detail[(detail.scenario == "s1") & (detail.approach == "ddpg")].iloc[0]
    assert row.collision_mean == pytest.approx(37.5) and row.timeout_mean == pytest.approx(12.5)
    assert row.n_seeds == 2


def test_table2_and_comparisons(sweep):
    _, out, _ = sweep
    md = (out / "table2.md").read_text()
    assert "| PDSRL-P | 4 x 1 | 75.0 (100) | 25.0 (0) |" in md
    comp = pd.read_csv(out / "comparisons.csv")
    r = comp[(comp["first"] == "pddrl") & (comp["second"] == "ddpg")].iloc[0]
    assert r.unit == "seed" and r.n == 2
    assert r.diff_success == pytest.approx(50.0) and r.p_improvement == pytest.approx(1.0)


def test_figures_exist(sweep):
    _, out, written = sweep
    for name in ("fig4_training_reward.png", "fig5_trajectories_s1.png", "fig5_trajectories_extra.png"):
        p = out / name
        assert p.is_file() and p.stat().st_size > 5000, name
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "fig4" in written


def test_training_runs_found_both_ways(sweep):
    from nav.report import find_evaluations, find_training_runs

    root, _, _ = sweep
    runs = find_training_runs([root], find_evaluations([root]))
    assert sorted((r["approach"], r["scenario"], r["seed"]) for r in runs) == [("pdsrl_p", "s1", 0), ("pdsrl_p", "s1", 1)]


def test_cli_and_errors(sweep, tmp_path, capsys):
    root, _, _ = sweep
    report_main([str(root), "--out", str(tmp_path / "r")])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert "table1_md" in json.loads(last)
    with pytest.raises(FileNotFoundError, match="no summary.json"):
        make_report([tmp_path / "r"], tmp_path / "r2")


def test_paper_dry_run_commands_compose(tmp_path, capsys):
    """python -m nav.paper --dry-run: the whole sweep as commands whose overrides the real configs accept."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from nav.evaluate import CONFIG_FILE
    from nav.paper import main as paper_main

    assert paper_main(["--dry-run", "--out", str(tmp_path)]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln and not ln.startswith("#")]
    train = [ln for ln in lines if " nav.train " in ln]
    evals = [ln for ln in lines if " nav.evaluate " in ln]
    assert len(train) == 8 * 4 * 3
    assert len(evals) == 8 * 4 * 3 + 8 * 3 + 5 * 3  # + Table II (S3 models on extra) + BBA on S1-S4, extra
    assert sum("scenario=extra" in e and "checkpoint=" in e and "eval.trials_per_target=3" in e for e in evals) == 24
    assert f"hydra.run.dir={tmp_path}/train/pdsrl_p/s3/seed2" in " ".join(train)
    assert lines[-1].endswith(f"nav.report {tmp_path} --out {tmp_path}/report")
    # every override of a --quick training command exists in the lead's train config
    from nav.paper import build_steps

    (cmd, _), *_ = build_steps(tmp_path, ["sac_p"], ["s2"], [0], quick=True)[0]
    overrides = [a for a in cmd[3:] if not a.startswith("hydra.")]
    with initialize_config_dir(str(CONFIGS), version_base=None):
        cfg = compose("train", overrides=overrides)
    assert cfg.agent.name == "sac_p" and cfg.replay.prioritized and int(cfg.scenario.total_frames) == 2000
    # and every evaluation override exists in configs/evaluate.yaml
    base = OmegaConf.load(CONFIG_FILE)
    _, ev, _ = build_steps(tmp_path, ["sac_p"], ["s3"], [0])
    for cmd, _ in ev:
        for a in cmd[3:]:
            key = a.split("=", 1)[0]
            assert OmegaConf.select(base, key, default="MISSING") != "MISSING", key
