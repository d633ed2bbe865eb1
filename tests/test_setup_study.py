"""experiments/setup_study.py: the factor overrides, the Fisher exact test and the table from exported runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments import setup_study as st


def test_fisher_exact_matches_reference_values():
    # R: fisher.test(matrix(c(8, 1, 2, 5), 2))$p.value = 0.03497; a table and its transpose agree
    assert st.fisher_exact(8, 2, 1, 5) == pytest.approx(0.034965, abs=1e-5)
    assert st.fisher_exact(8, 1, 2, 5) == pytest.approx(st.fisher_exact(8, 2, 1, 5))
    assert st.fisher_exact(300, 0, 300, 0) == 1.0
    assert st.fisher_exact(300, 0, 0, 300) < 1e-100
    assert st.fisher_exact(3, 0, 0, 3) == pytest.approx(0.1)  # 3 of 3 seeds against 0 of 3: not significant


def test_each_factor_switches_back_only_its_keys():
    assert st.overrides("c", "sac") == ["setup=authors", "env.action_map=affine", "env.v_range=[-0.12,0.15]",
                                        "env.w_max=1.0"]
    assert "agent.n_steps=1" in st.overrides("d", "ddpg")
    assert "agent.n_steps=5" in st.overrides("d", "pdsrl_p")
    assert set(st.DEFAULT_ORDER) == set(st.FACTORS)


def test_b1_is_the_first_half_of_b_alone():
    assert st.overrides("b1", "pdsrl_p") == ["setup=authors", "env.after_goal=stay"]
    assert set(st.FACTORS["b1"][1]) < set(st.FACTORS["b"][1])


def test_fixed_b_is_b_with_the_gamma_bug_fixed():
    assert set(st.FACTORS["fixed_b"][1]) == set(st.FACTORS["b"][1]) | set(st.FACTORS["d5"][1])
    assert st.overrides("fixed_b", "pdsrl_p")[:2] == ["setup=authors", "agent.bootstrap=gamma_n"]


def fake_run(root, approach, seed, success, online=None, trials=100):
    d = root / "train" / approach / "s1" / f"seed{seed}"
    (d / "eval_final").mkdir(parents=True)
    summary = {"frames": 60000, "final_eval": {"success": success}}
    if online is not None:
        summary["final_eval_online"] = {"success": online}
    (d / "summary.json").write_text(json.dumps(summary))
    (d / "eval_final" / "summary.json").write_text(json.dumps({"trials": trials}))
    (d / "metrics.csv").write_text("frames,episodes,episode_success_ma,actor_saturation,q_mean\n"
                                   "1000,10,0.5,0.2,150\n2000,30,1.0,0.4,330\n")


def test_table_counts_learned_seeds_and_tests_against_the_full_setup(tmp_path):
    full, study = tmp_path / "authors", tmp_path / "study"
    for k, s in enumerate((100.0, 100.0, 96.0)):
        fake_run(full, "ddpg", k, s, online=s - 10)
    for k, s in enumerate((0.0, 100.0, 20.0)):
        fake_run(study / "c", "ddpg", k, s)
    rows = {(c["factor"], c["approach"]): c for c in st.cells(full, study, approaches=("ddpg",))}
    f, c = rows[(st.FULL, "ddpg")], rows[("c", "ddpg")]
    assert (f["n"], f["learned"], f["mean"]) == (3, 3, pytest.approx(98.667, abs=1e-3))
    assert f["online"] == pytest.approx(88.667, abs=1e-3)
    assert (c["n"], c["learned"], c["mean"]) == (3, 1, 40.0)
    assert c["p"] == pytest.approx(st.fisher_exact(120, 180, 296, 4))
    assert c["p_seeds"] == pytest.approx(0.4)  # 1 of 3 learned against 3 of 3: P(1) + P(3) = (4 + 4) / C(6, 3)
    # (10 episodes x 0.5 + 20 x 1.0) goals in 2 000 frames; saturation: the last quarter of the rows
    assert f["goals_per_1k"] == pytest.approx(12.5)
    assert f["saturation"] == pytest.approx(0.4)
    assert f["q_late"] == pytest.approx(330.0)  # the critic's estimate over the last quarter of the rows
    assert rows[("a", "ddpg")]["n"] == 0
    fake_run(study / "e", "ddpg", 1, 0.0)  # a cell of one seed sits beside the full setup's same seed
    rows = {(c["factor"], c["approach"]): c for c in st.cells(full, study, approaches=("ddpg", "sac"))}
    md = st.table_md(list(rows.values()))
    assert "| c: affine action map (paper ranges) | ddpg | 1 of 3 | 40.0 (0 / 100 / 20) | 0, 1, 2 | 100 / 100 / 96 |" in md
    assert "| e: final-layer init 3e-3, default actor init | ddpg | 0 of 1 | 0.0 (0) | 1 | 100 |" in md
    assert "| a: radii 0.25 / 0.12, body collisions | ddpg | not run |" in md
    # d5 runs no SAC (its bootstrap is gamma^k already): the row says so instead of "not run"
    assert "| d5: 5-step returns kept, bootstrapped with gamma^5 (the gamma bug fixed) | sac | the full setup's runs" in md


def test_table_cli_writes_its_files(tmp_path):
    full, study, out = tmp_path / "authors", tmp_path / "study", tmp_path / "out"
    fake_run(full, "sac", 0, 100.0)
    assert st.main(["table", "--full", str(full), "--results", str(study), "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"table.md", "cells.csv", "fig_factors.png"}


def test_d5_skips_exactly_the_algorithms_that_bootstrap_with_gamma_n_already():
    import yaml

    by_algo = yaml.safe_load((Path(__file__).parents[1] / "configs/setup/authors.yaml").read_text())["setup"]["bootstrap_by_algo"]
    assert st.NO_OP["d5"] == {a for a, b in by_algo.items() if b == "gamma_n"}
    assert st.overrides("d5", "ddpg") == ["setup=authors", "agent.bootstrap=gamma_n"]


def test_d_is_skipped_where_the_paper_returns_are_the_authors_or_d5s():
    import yaml

    authors = yaml.safe_load((Path(__file__).parents[1] / "configs/setup/authors.yaml").read_text())
    assert authors["agent"]["n_steps"] == 5 == st.PAPER_N_STEPS["pddrl"] == st.PAPER_N_STEPS["pdsrl"]
    # PDDRL: 5 steps, gamma^5 in both setups; PDSRL: the paper's returns are d5's (5 steps, gamma^5)
    assert st.is_no_op("d", "pddrl_p") and not st.is_no_op("d", "pdsrl_p")
    assert st.same_as("d", "pdsrl_p") == "d5" and st.same_as("d", "ddpg") is None and st.same_as("d5", "pdsrl") is None
    row = {"factor": "d", "approach": "pdsrl_p", "n": 0}
    assert "the d5 cell's runs" in st.table_md([row])


def test_an_interrupted_factor_stops_the_study(monkeypatch, capsys):
    """SIGTERM / Ctrl-C reaches nav.paper, whose runs checkpoint; the study must not go on to the next factor."""
    import nav.sweep.paper as paper

    calls = []
    monkeypatch.setattr(paper, "main", lambda argv: calls.append(argv) or paper.INTERRUPTED)
    assert st.main(["run", "--factors", "c", "a", "--approaches", "ddpg"]) == paper.INTERRUPTED
    assert len(calls) == 1 and "runs/setup_study/c" in calls[0]
    assert "interrupted" in capsys.readouterr().out


def test_the_fixed_row_takes_d5_cells_where_d5_changes_the_approach_and_full_runs_where_it_does_not(tmp_path):
    full, study = tmp_path / "authors", tmp_path / "study"
    for k in range(3):
        fake_run(full, "ddpg", k, 0.0)  # the gamma bug: replaced by its d5 cell
        fake_run(full, "sac", k, 100.0)  # gamma_n already: d5 is a no-op, the full runs stand
        fake_run(study / "d5", "ddpg", k, (100.0, 100.0, 0.0)[k])
    fake_run(study / "d5", "ddpg_p", 0, 96.0)
    row = {c["approach"]: c for c in st.fixed_row(full, study)}
    assert [c for c in row] == list(st.TABLE_ORDER)
    assert (row["ddpg"]["source"], row["ddpg"]["learned"], row["ddpg"]["n"]) == ("d5", 2, 3)
    assert (row["sac"]["source"], row["sac"]["mean"]) == ("full setup", 100.0)
    assert row["ddpg_p"]["n"] == 1 and row["pdsrl"]["n"] == 0
    md = st.fixed_md(list(row.values()))
    assert "| final success %, per seed | 100 / 100 / 0 | 100 / 100 / 100 | 96 | not run |" in md
    assert "| online actor %, per seed | – / – / – | – / – / – | – | not run |" in md  # none recorded here
    assert "5 of 6 runs learn S1 in the 2 approaches with 3 seeds" in md
    # the factor table gains the ddpg_p cell that was run, and no "not run" rows for it
    assert st.study_approaches(study) == (*st.APPROACHES, "ddpg_p")
    md = st.table_md(st.cells(full, study, approaches=st.study_approaches(study)))
    assert [line for line in md.splitlines() if "| ddpg_p |" in line] == [
        next(line for line in md.splitlines() if line.startswith("| d5:") and "| ddpg_p |" in line)]


def test_the_both_bugs_fixed_row_runs_every_approach_and_reads_only_its_own_cells(tmp_path):
    assert st.overrides("fixed", "sac") == ["setup=authors", "agent.bootstrap=gamma_n", "env.goal_rejection=true"]
    assert st.overrides("fixed_a", "sac") == [*st.overrides("fixed", "sac"), "env.goal_radius=0.25",
                                              "env.collision_range=0.12", "env.body_collision=true"]
    assert not any(st.is_no_op("fixed", a) for a in st.TABLE_ORDER)  # goal rejection changes every approach
    full, study = tmp_path / "authors", tmp_path / "study"
    fake_run(full, "sac", 0, 100.0)  # a full-setup run is no stand-in here: the goals differ
    fake_run(study / "d5", "ddpg", 0, 100.0)
    fake_run(study / "fixed", "ddpg", 0, 40.0)
    row = {c["approach"]: c for c in st.fixed_row(full, study, factor="fixed")}
    assert (row["ddpg"]["source"], row["ddpg"]["mean"]) == ("fixed", 40.0)
    assert row["sac"]["n"] == 0 and row["sac"]["source"] == "fixed"
    out = tmp_path / "out"
    assert st.main(["table", "--full", str(full), "--results", str(study), "--out", str(out)]) == 0
    md = (out / "table.md").read_text()
    both = md.split("## S1 under setup=authors_fixed")[1]
    assert "| final success %, per seed | 40 | not run |" in both


def test_run_passes_extra_train_args_after_each_cells_own(monkeypatch, tmp_path):
    import nav.sweep.paper as paper

    seen = []
    monkeypatch.setattr(paper, "main", lambda argv: seen.append(argv) or 0)
    assert st.main(["run", "--factors", "fixed_a", "--approaches", "sac", "--seeds", "0", "--out", str(tmp_path),
                    "--results", str(tmp_path / "r"), "--train-arg", "optim.precision=fp32"]) == 0
    (argv,) = seen
    args = [argv[k + 1] for k, a in enumerate(argv) if a == "--train-arg"]
    assert args == [*st.overrides("fixed_a", "sac"), "optim.precision=fp32"]
