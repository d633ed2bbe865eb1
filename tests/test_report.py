"""nav.report on a small fake sweep built through the real writers (nav.evaluation.protocol.write_results and a
real BBA evaluation): table cells, CIs, paired comparisons, Table II and non-empty PNGs."""

import json
import pathlib
import shutil

import numpy as np
import pandas as pd
import pytest

from nav.evaluation.protocol import evaluate_policy, make_trials_frame, summarize, write_results
from nav.reporting.cli import main as report_main
from nav.reporting.cli import make_report

CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "configs"
TARGETS = np.array([[-1.5, -1.5], [1.5, -1.5], [-1.5, 1.5], [1.5, 1.5]])


def fake_eval(root, approach, scenario, seed, outcomes, train_scenario=None, run_dir=None, name=None):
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
    return write_results(root / "eval" / approach / scenario / (name or f"seed{seed}"), trials, summary, poses, Sc)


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
    # the same policy with another trial count: its own Table II row (the paper's 12 trials beside 100)
    fake_eval(root, "pdsrl_p", "extra", 0, [1, 2, 2, 2, 1, 1, 1, 1], train_scenario="s3", name="seed0_t2")
    # a shorter extra look at a Table I policy: the cell keeps the evaluation with the most trials (50 %)
    fake_eval(root, "ddpg", "s1", 0, [2, 2], name="seed0_short")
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
    assert "| PDSRL-P | 8 x 1 | 62.5 (100) | 37.5 (0) |" in md
    assert md.index("| PDSRL-P | 4 x 1") < md.index("| PDSRL-P | 8 x 1")
    assert "| S1 | S2 | PDSRL-P | 4 x 1 | 100.0 |" in (out / "transfer.md").read_text()  # trained S1, run on S2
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
    assert "fig_periodic" not in written  # no run here logged a periodic evaluation


def test_training_runs_found_both_ways(sweep):
    from nav.reporting.tables import find_evaluations, find_training_runs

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


ARENA_XML = """<mujoco model="my_arena">
  <compiler angle="degree"/>
  <include file="{robot}"/>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1" contype="0" conaffinity="0"/>
    <geom name="wall_north" type="box" pos="0 1.425 0.2" size="1.5 0.075 0.2" rgba="0.6 0.6 0.65 1"/>
    <geom name="wall_south" type="box" pos="0 -1.425 0.2" size="1.5 0.075 0.2" rgba="0.6 0.6 0.65 1"/>
    <geom name="wall_east" type="box" pos="1.425 0 0.2" size="0.075 1.5 0.2" rgba="0.6 0.6 0.65 1"/>
    <geom name="wall_west" type="box" pos="-1.425 0 0.2" size="0.075 1.5 0.2" rgba="0.6 0.6 0.65 1"/>
    <geom name="post" type="cylinder" pos="0.7 0.7 0.2" size="0.15 0.2" rgba="0.5 0.5 0.5 1"/>
  </worldbody>
</mujoco>
"""
ARENA_YAML = """start_pose: [0.0, 0.0, 0.0]
targets: [[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 0.2]]
goal_region: [-1.15, 1.15, -1.15, 1.15]
"""


def test_report_on_a_users_own_arena(tmp_path):
    """python -m nav.evaluate agent=bba scenario=/path/my_arena.xml, then nav.report: a Table I row and a
    trajectory figure for the arena (Table I used to assume the paper's scenarios: KeyError 'success_mean')."""
    from nav.scenarios import ROBOT_XML

    xml = tmp_path / "arenas" / "My_Arena.xml"
    xml.parent.mkdir()
    xml.write_text(ARENA_XML.format(robot=ROBOT_XML))
    xml.with_suffix(".yaml").write_text(ARENA_YAML)
    root = tmp_path / "X"
    _, s = evaluate_policy("bba", str(xml), trials_per_target=1, seed=0, out_dir=root / "bba",
                           meta={"agent": "bba", "approach": "bba", "train_scenario": None})
    # a model trained on the arena (its config names the MJCF path) and one trained on S1, both run there
    fake_eval(root, "pdsrl", "My_Arena", 0, [1, 1, 2, 1], train_scenario=str(xml))
    fake_eval(root, "ddpg", "My_Arena", 0, [1, 2, 2, 2], train_scenario="s1")
    written = make_report([root], tmp_path / "report")
    wide = pd.read_csv(tmp_path / "report" / "table1.csv", index_col=0)
    assert list(wide.index) == ["s1", "s2", "s3", "s4", "my_arena"]
    assert wide.loc["my_arena", "BBA"] == pytest.approx(s["success"])
    assert wide.loc["my_arena", "PDSRL"] == pytest.approx(75.0)  # trained there: a Table I cell
    assert np.isnan(wide.loc["my_arena", "DDPG"]) and np.isnan(wide.loc["s1", "BBA"])
    assert "| MY_ARENA | " in (tmp_path / "report" / "table1.md").read_text()
    assert "| S1 | MY_ARENA | DDPG | 4 x 1 | 25.0 |" in (tmp_path / "report" / "transfer.md").read_text()
    fig = written["fig5_my_arena"]
    assert fig.is_file() and fig.stat().st_size > 5000


def test_report_with_only_a_users_arena_through_the_cli(tmp_path, capsys):
    """The reported crash: ``python -m nav.report X`` with nothing but one arena evaluation in X."""
    from nav.scenarios import ROBOT_XML

    xml = tmp_path / "my_arena.xml"
    xml.write_text(ARENA_XML.format(robot=ROBOT_XML))
    xml.with_suffix(".yaml").write_text(ARENA_YAML)
    evaluate_policy("bba", str(xml), trials_per_target=1, seed=0, out_dir=tmp_path / "X", max_steps=100)
    report_main([str(tmp_path / "X")])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert pathlib.Path(out["fig5_my_arena"]).is_file()
    assert "| MY_ARENA |" in pathlib.Path(out["table1_md"]).read_text()


# ------------------------------------------------------------------------------------------ a nav.paper export
def _metrics(run, segments):
    """metrics.csv through the real writer: ``segments`` = lists of rows, each segment after the first written
    as a resumed run (MetricsCSV(resume_frames=...)), whose time_total restarts."""
    from nav.logging import MetricsCSV

    for k, rows in enumerate(segments):
        m = MetricsCSV(run / "metrics.csv", resume_frames=segments[k - 1][-1]["frames"] if k else None)
        for r in rows:
            m.write({"episode_reward_ma": r["frames"] / 100.0, **r})
        m.close()


def _row(frames, t, eval_frames=None, success=None):
    ev = {} if eval_frames is None else {"eval_frames": eval_frames, "eval_success": float(success)}
    return {"frames": frames, "time_total": float(t), **ev}


def fake_run(sweep, approach, scenario, seed, segments, final_outcomes=None, crash=None):
    """One ``nav.paper`` training run dir: .hydra/config.yaml, metrics.csv, and either the final evaluation
    (eval_final/ through write_results, plus training's summary.json) or a crashed.json as nav.paper writes it."""
    run = sweep / "train" / approach / scenario / f"seed{seed}"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text(f"agent:\n  name: {approach}\nscenario:\n  name: {scenario}\nseed: {seed}\n")
    _metrics(run, segments)
    if crash is not None:
        (run / "crashed.json").write_text(json.dumps({"exit_code": 1, "log_tail": crash}, indent=1))
        return run
    ev = fake_eval(sweep, approach, scenario, seed, final_outcomes)  # eval/... : move it to the run's eval_final
    ev.rename(run / "eval_final")
    (run / "summary.json").write_text(json.dumps({"agent": approach, "scenario": scenario, "seed": seed,
                                                  "frames": segments[-1][-1]["frames"], "wall_time_s": 1.0}))
    return run


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A sweep of S1 only, exported by nav.paper.export_results (the real layout of results/):
    PDSRL-P seeds 0-2 (seed 0 resumed once, reaches 95 % at 4000 frames after 40 s of training; seed 1 never;
    seed 2 at 2000 frames, 20 s), PDDRL seeds 0-1 (fewer seeds), DDPG seed 0 crashed + seed 1 done, SAC seed 0
    crashed only."""
    from nav.sweep.paper import export_results

    root = tmp_path_factory.mktemp("paper")
    sweep, res = root / "sweep", root / "results"
    fake_run(sweep, "pdsrl_p", "s1", 0, [
        [_row(1000, 10), _row(2000, 20), _row(3000, 30, 2000, 50)],
        [_row(4000, 10, 2000, 50), _row(5000, 20, 4000, 100), _row(6000, 30, 6000, 100)],  # resumed: clock restarts
    ], [1, 1, 1, 1])
    fake_run(sweep, "pdsrl_p", "s1", 1, [[_row(1000, 5, 1000, 50), _row(2000, 10, 2000, 90)]], [1, 1, 1, 2])
    fake_run(sweep, "pdsrl_p", "s1", 2, [[_row(1000, 10, 1000, 25), _row(2000, 20, 2000, 95)]], [1, 1, 1, 1])
    fake_run(sweep, "pddrl", "s1", 0, [[_row(1000, 10)]], [1, 1, 2, 2])  # no periodic evaluation
    fake_run(sweep, "pddrl", "s1", 1, [[_row(1000, 10)]], [1, 1, 1, 1])
    fake_run(sweep, "ddpg", "s1", 0, [[_row(1000, 10)]], crash="Traceback ...\nValueError: batch_size | abc")
    fake_run(sweep, "ddpg", "s1", 1, [[_row(1000, 10, 1000, 100)]], [1, 2, 1, 2])
    fake_run(sweep, "sac", "s1", 0, [[_row(1000, 10)]], crash="out of memory")
    assert export_results(sweep, res, python="true") == 6  # "true": no actor export in a test
    assert not (res / "train" / "ddpg" / "s1" / "seed0" / "metrics.csv").exists()  # a crashed run: crashed.json only
    return res


def test_first_reaching_reads_every_evaluation_from_evals_csv(tmp_path):
    """metrics.csv repeats the latest evaluation per log row, so one that finished between two rows behind another
    is missing there (1500 frames here); evals.csv, written by the same MetricsCSV, has each, and wins."""
    from nav.logging import EVAL_COLUMNS, MetricsCSV
    from nav.reporting.tables import first_reaching

    _metrics(tmp_path, [[_row(1000, 10, 1000, 50), _row(2000, 20, 2000, 60), _row(3000, 30, 3000, 100)]])
    assert first_reaching(tmp_path / "metrics.csv", 95)["frames"] == 3000
    m = MetricsCSV(tmp_path / "evals.csv", columns=EVAL_COLUMNS, key="eval_frames")
    for f, s in ((1000, 50.0), (1500, 95.0), (2000, 60.0), (3000, 100.0)):
        m.write({"eval_frames": f, "eval_success": s, "frames": f + 100})
    m.close()
    got = first_reaching(tmp_path / "metrics.csv", 95)
    assert got["frames"] == 1500 and got["time_s"] == pytest.approx(15.0)
    # a resume from 1800 frames drops the evaluations past it (they are run again), like metrics.csv's rows
    MetricsCSV(tmp_path / "evals.csv", resume_frames=1800, columns=EVAL_COLUMNS, key="eval_frames").close()
    assert list(pd.read_csv(tmp_path / "evals.csv")["eval_frames"]) == [1000, 1500]


def test_periodic_table_sets_the_late_evaluations_beside_the_final_one(results):
    """periodic.md: per cell, Table I's final success beside the mean of the periodic evaluations of the last
    quarter of each run's frames (one row per evaluation, not per log row) and the best one; runs without
    periodic evaluations (PDDRL here) or without a final one (a crash) are left out."""
    written = make_report([results], results / "report")
    df = pd.read_csv(written["periodic_md"].with_suffix(".csv")).set_index(["scenario", "approach"])
    # seed 0: evaluations 50 @2000 (logged twice), 100 @4000 and @6000 of 6000 frames: late (>= 4500) = 100
    # seed 1: 50 @1000, 90 @2000, final 75; seed 2: 25, 95, final 100
    r = df.loc[("s1", "pdsrl_p")]
    assert r.n_seeds == 3 and r.n_late_evals == 3
    assert r.final_mean == pytest.approx((100 + 75 + 100) / 3) and r.late_mean == pytest.approx((100 + 90 + 95) / 3)
    assert r.best_mean == pytest.approx(95.0)
    assert r.per_seed == "0: 100 / 100 / 100@4k; 1: 75 / 90 / 90@2k; 2: 100 / 95 / 95@2k"
    assert df.loc[("s1", "ddpg")].per_seed == "1: 50 / 100 / 100@1k"  # seed 0 crashed: no final evaluation
    assert ("s1", "pddrl") not in df.index
    md = written["periodic_md"].read_text()
    assert "| S1 | PDSRL-P | 3 | 91.7" in md and "| +3.3 |" in md
    # late - final per run: 0, +15, -5 (PDSRL-P), +50 (DDPG seed 1)
    assert ("Over the 4 of 4 runs where either is above 0: late − final +15.0 points on average (median +7.5), "
            "17.5 in absolute value") in md and "the final one above the late ones in 1; 1 of them differ by 25 points or more" in md
    fig = written["fig_periodic"]
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.stat().st_size > 5000
    runs = pd.read_csv(written["periodic_md"].parent / "periodic_runs.csv")
    assert len(runs) == 4 and list(runs[runs.approach == "ddpg"][["seed", "final", "late"]].iloc[0]) == [1, 50, 100]


def test_learning_speed_per_run_and_cell(results):
    written = make_report([results], results / "report")
    runs = pd.read_csv(written["learning_speed_md"].parent / "learning_speed_runs.csv").set_index(["approach", "seed"])
    assert runs.loc[("pdsrl_p", 0), "frames"] == 4000 and runs.loc[("pdsrl_p", 0), "time_s"] == pytest.approx(40.0)
    assert runs.loc[("pdsrl_p", 1), "status"] == "never" and runs.loc[("pdsrl_p", 1), "frames_to_95"] == "never"
    assert runs.loc[("pdsrl_p", 2), "frames"] == 2000 and runs.loc[("pdsrl_p", 2), "time_s"] == pytest.approx(20.0)
    assert runs.loc[("pddrl", 0), "status"] == "no_eval"
    cells = pd.read_csv(written["learning_speed_csv"]).set_index("approach")
    c = cells.loc["pdsrl_p"]
    assert (c.n_runs, c.n_evaluated, c.n_reached) == (3, 3, 2)
    assert float(c.frames_to_95_mean) == pytest.approx(3000.0) and float(c.time_to_95_s_mean) == pytest.approx(30.0)
    assert cells.loc["ddpg", "frames_to_95_mean"] != "never"  # seed 1 at its first evaluation
    md = written["learning_speed_md"].read_text()
    assert "| S1 | PDSRL-P | 2/3 | 3,000 | 30 s | 0: 4000; 1: never; 2: 2000 |" in md
    assert "| S1 | PDDRL | 0/0 | no eval | no eval |" in md and cells.loc["pddrl", "frames_to_95_mean"] == "no eval"


def test_learning_speed_without_runs():
    from nav.reporting.tables import learning_speed

    runs, cells = learning_speed([])
    assert runs.empty and cells.empty and "n_reached" in cells.columns


def test_table1_shows_seeds_and_crashes(results):
    make_report([results], results / "report")
    md = (results / "report" / "table1.md").read_text()
    row = next(ln for ln in md.splitlines() if ln.startswith("| S1 |"))
    cells = dict(zip(["BBA", "DDPG", "SAC", "DDPG-P", "SAC-P", "PDDRL", "PDSRL", "PDDRL-P", "PDSRL-P"],
                     [c.strip() for c in row.split("|")[2:-1]], strict=True))
    assert cells["PDSRL-P"].startswith("91.7 [") and "(n=" not in cells["PDSRL-P"]  # the fullest cell: 3 seeds
    assert cells["PDDRL"] == "75.0 [50.0, 100.0] (n=2) (100)"
    assert cells["DDPG"] == "50.0 (n=1) +1 crashed (100)"
    assert cells["SAC"] == "crashed (100)"
    assert cells["BBA"] == "– (100)" and "| S2 | – (62)" in md  # no run at all: empty
    assert "| S1 | SAC | 0 | 1 | out of memory |" in md  # the crashed runs' list
    assert "ValueError: batch_size \\| abc" in md
    detail = pd.read_csv(results / "report" / "table1_detail.csv").set_index(["scenario", "approach"])
    assert detail.loc[("s1", "ddpg"), "n_crashed"] == 1 and detail.loc[("s1", "ddpg"), "n_seeds"] == 1
    wide = pd.read_csv(results / "report" / "table1.csv", index_col=0)
    assert np.isnan(wide.loc["s1", "SAC"]) and wide.loc["s1", "DDPG"] == pytest.approx(50.0)


def test_stale_crash_of_a_finished_run_is_not_counted(results, tmp_path):
    """A crashed.json left over by an older export beside a run that has since finished."""
    import shutil

    res = tmp_path / "results"
    shutil.copytree(results, res)
    (res / "train" / "pdsrl_p" / "s1" / "seed0" / "crashed.json").write_text('{"exit_code": 1, "log_tail": "x"}')
    make_report([res], tmp_path / "r")
    md = (tmp_path / "r" / "table1.md").read_text()
    s1 = next(ln for ln in md.splitlines() if ln.startswith("| S1 |"))
    assert "PDSRL-P | 0 |" not in md and s1.endswith("| 91.7 [75.0, 100.0] (100) |")  # PDSRL-P: no "+1 crashed"


def test_cli_on_results_is_deterministic(results, capsys):
    """``python -m nav.report results/`` (default out results/report), twice: the same tables."""
    def tables():
        report_main([str(results)])
        capsys.readouterr()
        out = results / "report"
        return {p.name: p.read_text() for p in sorted(out.iterdir()) if p.suffix in (".md", ".csv")}

    first, second = tables(), tables()
    assert "learning_speed.md" in first and "table1.md" in first
    assert first == second


def test_report_with_only_crashed_runs(tmp_path):
    res = tmp_path / "results" / "train" / "sac" / "s2" / "seed0"
    res.mkdir(parents=True)
    (res / "crashed.json").write_text(json.dumps({"exit_code": 137, "log_tail": "Killed"}))
    make_report([tmp_path / "results"], tmp_path / "r")
    md = (tmp_path / "r" / "table1.md").read_text()
    assert "| S2 | – (62) | – (100) | crashed (0) |" in md and "| S2 | SAC | 0 | 137 | Killed |" in md
    assert "no training runs" in (tmp_path / "r" / "learning_speed.md").read_text()


def test_exported_run_counts_once_beside_its_original(tmp_path):
    """Table II's evaluations point at the run's original directory; where that still exists beside the exported
    copy the report is given, Fig. 4 must see one run, the copy (it said 2 seeds for 1 on the sweep machine)."""
    from nav.reporting.tables import find_evaluations, find_training_runs

    original = tmp_path / "sweep" / "train" / "pdsrl" / "s3" / "seed0"
    (original / ".hydra").mkdir(parents=True)
    pd.DataFrame({"frames": [1000, 2000], "episode_reward_ma": [0.0, 150.0]}).to_csv(original / "metrics.csv",
                                                                                    index=False)
    (original / ".hydra" / "config.yaml").write_text("agent:\n  name: pdsrl\nscenario:\n  name: s3\nseed: 0\n")
    results = tmp_path / "results"
    import shutil

    shutil.copytree(original, results / "train" / "pdsrl" / "s3" / "seed0")
    fake_eval(results, "pdsrl", "extra", 0, [1, 2, 1, 3], train_scenario="s3", run_dir=original)
    runs = find_training_runs([results], find_evaluations([results]))
    assert [(r["approach"], r["scenario"], r["seed"]) for r in runs] == [("pdsrl", "s3", 0)]
    assert results in runs[0]["metrics_path"].parents
    # without the copy, the evaluation's run_dir still finds the run
    shutil.rmtree(results / "train")
    runs = find_training_runs([results], find_evaluations([results]))
    assert [r["metrics_path"] for r in runs] == [original / "metrics.csv"]


def test_sampled_evaluations_stay_out_of_table1_and_sit_beside_it_in_sampled_md(tmp_path):
    """A summary.json marked "action": "sample" (nav.train's eval_final_sample/) has Table I's identity but never
    replaces its deterministic cell, even when newer; sampled.md pairs the two by seed, and a seed without a
    sampled evaluation is left out of the pair."""
    det0 = fake_eval(tmp_path, "pdsrl", "s2", 0, [1, 3, 3, 3])  # 25 %
    fake_eval(tmp_path, "pdsrl", "s2", 1, [1, 1, 3, 3])  # 50 %
    fake_eval(tmp_path, "pdsrl", "s2", 2, [3, 3, 3, 3])  # 0 %, no sampled evaluation
    for seed, outcomes in ((0, [1, 1, 1, 1]), (1, [1, 1, 1, 3])):  # 100 %, 75 %
        d = fake_eval(tmp_path, "pdsrl", "s2", seed, outcomes, name=f"seed{seed}_sample")
        s = json.loads((d / "summary.json").read_text())
        (d / "summary.json").write_text(json.dumps({**s, "action": "sample"}))
    assert det0.exists()
    out = tmp_path / "report"
    written = make_report([tmp_path], out)
    detail = pd.read_csv(out / "table1_detail.csv")
    row = detail[(detail.approach == "pdsrl") & (detail.scenario == "s2")].iloc[0]
    assert row.success_mean == pytest.approx(25.0) and row.n_seeds == 3
    sm = pd.read_csv(out / "sampled.csv")
    assert len(sm) == 1 and sm.n_seeds.iloc[0] == 2
    assert sm.deterministic_mean.iloc[0] == pytest.approx(37.5) and sm.sampled_mean.iloc[0] == pytest.approx(87.5)
    assert sm.diff_mean.iloc[0] == pytest.approx(50.0) and sm.per_seed.iloc[0] == "0: 25 -> 100; 1: 50 -> 75"
    assert "| S2 | PDSRL | 2 |" in written["sampled_md"].read_text()


def test_a_second_setup_stays_out_of_the_main_tables_and_sits_beside_them_in_setups_md(tmp_path):
    """results/ holding results/authors/ (setup=authors runs, with their target and online actors' evaluations):
    Table I is the paper setup's, unchanged; setups.md shows both setups, the best seeds and both actors."""
    root = tmp_path / "results"
    fake_eval(root, "ddpg", "s1", 0, [1, 2, 3, 3])  # paper setup: 25 %
    fake_eval(root, "ddpg", "s1", 1, [1, 1, 3, 3])  # 50 %
    make_report([root], tmp_path / "alone")
    authors = root / "authors" / "train" / "ddpg" / "s1"
    for seed, target, online in ((0, [1, 1, 1, 1], [1, 1, 1, 2]), (1, [1, 1, 1, 2], [2, 2, 2, 2])):
        run = authors / f"seed{seed}"
        run.mkdir(parents=True)
        (run / "config.yaml").write_text(f"setup:\n  name: authors\nagent:\n  name: ddpg\nseed: {seed}\n")
        for sub, outcomes, actor in (("eval_final", target, "target"), ("eval_final_online", online, "online")):
            d = fake_eval(run, "ddpg", "s1", seed, outcomes, name=f"seed{seed}")
            (run / sub).parent.mkdir(parents=True, exist_ok=True)
            pathlib.Path(d).rename(run / sub)
            s = json.loads((run / sub / "summary.json").read_text())
            (run / sub / "summary.json").write_text(json.dumps({**s, "actor": actor}))
    d = fake_eval(authors / "seed1", "ddpg", "s1", 1, [1, 1, 1, 1], name="best")  # the best periodic snapshot
    pathlib.Path(d).rename(authors / "seed1" / "eval_final_best")
    make_report([root], tmp_path / "both")
    assert (tmp_path / "alone" / "table1.md").read_text() == (tmp_path / "both" / "table1.md").read_text()
    assert not (tmp_path / "alone" / "setups.md").exists()
    rows = pd.read_csv(tmp_path / "both" / "setups.csv")
    paper = rows[(rows.setup == "paper") & (rows.approach == "ddpg")].iloc[0]
    auth = rows[(rows.setup == "authors") & (rows.approach == "ddpg")].iloc[0]
    assert (paper.success_mean, paper.best_success, paper.best_seed) == (37.5, 50.0, 1)
    assert (auth.success_mean, auth.best_success, auth.best_seed, auth.eval_actor) == (87.5, 100.0, 0, "target")
    assert (auth.target_actor_mean, auth.online_actor_mean) == (87.5, 37.5)
    md = (tmp_path / "both" / "setups.md").read_text()
    assert "| S1 | paper | 37.5 [25.0, 50.0] (n=2) |\n| S1 | authors | 87.5 [75.0, 100.0] (n=2) |" in md
    assert "| S1 | paper's Table I | 100 |" in md
    assert "| S1 | authors | 100 (seed 0) |" in md
    assert "| S1 | authors | 87.5 / 37.5 |" in md and "| S1 | paper | – / 37.5 |" in md
    assert "| S1 | authors | 100.0 / 100 (n=1) |" in md  # the snapshot, not Table I's number (87.5)
    # the authors' tree on its own: its own Table I, the target actor's numbers
    make_report([root / "authors"], tmp_path / "authors_alone")
    assert "87.5" in (tmp_path / "authors_alone" / "table1.md").read_text()


def test_setups_figure_puts_each_cell_trained_under_two_setups_on_the_updates_axis(tmp_path):
    """fig_setups_periodic.png: a cell trained under `paper` (one update per frame after 1 000 random frames) and
    `authors` (one update per 2 frames) is drawn against updates read from each run's metrics.csv, with its final
    evaluation at the last update; a cell trained under one setup only is not drawn."""
    from nav.reporting.figures import setups_curves
    from nav.reporting.tables import find_evaluations, find_training_runs

    root = tmp_path / "results"

    def run(tree, approach, seed, rows, outcomes, setup=None):
        r = fake_run(tree, approach, "s1", seed, [[{**_row(f, f / 100, f, s), "updates": u} for f, u, s in rows]], outcomes)
        if setup:
            (r / ".hydra" / "config.yaml").write_text(f"setup:\n  name: {setup}\nagent:\n  name: {approach}\n"
                                                      f"scenario:\n  name: s1\nseed: {seed}\n")
        return r

    run(root, "sac", 0, [(2000, 1000, 0), (4000, 3000, 25)], [1, 2, 2, 2])          # paper: 25 %
    run(root / "authors", "sac", 0, [(2000, 1000, 50), (4000, 2000, 100)], [1, 1, 1, 1], setup="authors")
    run(root, "ddpg", 0, [(2000, 1000, 0)], [1, 1, 1, 1])                           # one setup only
    evals = find_evaluations([root])
    cells = setups_curves(find_training_runs([root], evals), evals)
    assert list(cells) == [("s1", "sac")]
    (pa, p_seed, p_upd, p_succ, p_fin), (au, _, a_upd, a_succ, a_fin) = cells[("s1", "sac")]
    assert (pa, au, p_seed) == ("paper", "authors", 0)
    assert list(p_upd) == [1000, 3000] and list(a_upd) == [1000, 2000]  # the same frames, half the updates
    assert list(a_succ) == [50, 100] and p_fin == (3000, 25.0) and a_fin == (2000, 100.0)
    written = make_report([root], tmp_path / "report")
    png = written["fig_setups"].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    shutil.rmtree(root / "authors")
    assert "fig_setups" not in make_report([root], tmp_path / "report_one_setup")


def test_docs_results_md_is_what_nav_report_writes_from_the_committed_report():
    """docs/results.md is composed by nav.report from results/report/ (``--docs``): it cannot drift from the runs."""
    from nav.reporting.cli import results_doc

    root = pathlib.Path(__file__).resolve().parent.parent
    doc = root / "docs" / "results.md"
    assert doc.read_text() == results_doc(root / "results" / "report", doc, "results/")


def test_two_runs_claiming_one_cell_are_named(tmp_path, capsys):
    """A study that exports setup=authors runs with changed keys into the tree the report reads would silently
    replace the setup's own runs (the newer wins): the report names both runs."""
    from nav.reporting.tables import find_evaluations

    ev = {"success": 100.0, "scenario": "s1", "train_scenario": "s1", "approach": "ddpg", "seed": 0, "trials": 100,
          "setup": "authors"}
    for tree in ("authors", "study"):
        d = tmp_path / tree / "train" / "ddpg" / "s1" / "seed0" / "eval_final"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(ev))
    assert len(find_evaluations([tmp_path])) == 1
    err = capsys.readouterr().err
    assert "two runs give the same cell" in err and "authors/train" in err and "study/train" in err
    again = tmp_path / "authors" / "train" / "ddpg" / "s1" / "seed0" / "eval_final_best"  # the same run: silent
    again.mkdir()
    (again / "summary.json").write_text(json.dumps(ev))
    find_evaluations([tmp_path / "authors"])
    assert "two runs" not in capsys.readouterr().err


def test_periodic_summary_groups_the_long_scenarios_apart_from_s1(tmp_path):
    """S1 trains 30 000 frames and S2-S4 200 000, so periodic.md summarises S2-S4 together besides each scenario."""
    from nav.reporting.tables import write_periodic_md

    per_run = pd.DataFrame({"scenario": ["s1", "s1", "s2", "s2", "s3", "s3"], "approach": ["pdsrl"] * 6,
                            "seed": [0, 1] * 3, "final": [100.0, 0, 80, 40, 0, 50], "late": [50.0, 0, 60, 70, 0, 50]})
    write_periodic_md(tmp_path / "p.md", pd.DataFrame(), per_run)
    md = (tmp_path / "p.md").read_text()
    # S2-S3: the runs at 80/60, 40/70, 50/50 (s3 seed 0 is 0 in both): -20, +30, 0
    assert ("**S2-S3.** Over the 3 of 4 runs where either is above 0: late − final +3.3 points on average "
            "(median +0.0), 16.7 in absolute value") in md
    assert "**all scenarios.** Over the 4 of 6 runs" in md and "**S1.**" not in md  # one S1 run: no sentence
    assert md.index("**all scenarios.**") < md.index("**S2-S3.**") < md.index("**S2.**")
