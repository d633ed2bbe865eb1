"""experiments.gym_table: the gym_baseline results table (seeds side by side, mean, spread, goal)."""

from __future__ import annotations

import json

import pytest

from experiments import gym_table as gt

REF = {"algo": "sac", "mean": -156.995, "std": 88.714, "steps": 20000, "source": "rl-baselines3-zoo benchmark.md"}


def line(agent, seed, final, prioritized=False, task="Pendulum-v1"):
    return json.dumps({"task": task, "agent": agent, "seed": seed, "prioritized": prioritized,
                       "final_return": final, "frames": 20000, "updates_per_s": 20.0, "reference": REF})


def test_rows_group_seeds_and_a_rerun_replaces_its_line(tmp_path):
    f = tmp_path / "runs.jsonl"
    f.write_text("\n".join([line("sac", 0, -300.0), line("sac", 1, -150.0), line("sac", 2, -180.0),
                            line("sac", 0, -140.0),  # seed 0 again: the later line counts
                            line("ddpg", 0, -500.0), line("sac", 0, -900.0, prioritized=True)]) + "\n")
    table = gt.rows(gt.read_runs([f]))
    by = {r["agent"]: r for r in table}
    assert [r["agent"] for r in table] == ["sac", "sac_p", "ddpg"]
    assert by["sac"]["finals"] == [-140.0, -150.0, -180.0] and by["sac"]["mean"] == pytest.approx(-156.667, abs=1e-3)
    assert by["sac"]["std"] == pytest.approx(20.817, abs=1e-3)
    md = gt.table_md(table)
    assert "| Pendulum-v1 | sac | 20000 | -140 / -150 / -180 (seeds 0, 1, 2) | -156.7 | 20.8 |" in md
    assert md.splitlines()[-1].endswith("| no (>= -250) |")  # ddpg's -500 misses Pendulum's -250 goal
    assert "SAC -157 +- 89 (20k) | yes (>= -250) |" in md
    assert gt.table_md(table, -100.0).splitlines()[2].endswith("| no (>= -100) |")  # --goal overrides it


def test_a_task_is_held_to_its_references_solved_return(tmp_path):
    """InvertedPendulum-v5's reference says solved at 950: a mean of 79 is not, though it is above Pendulum's -250."""
    f = tmp_path / "ip.jsonl"
    r = json.loads(line("pdsrl", 0, 79.2, task="InvertedPendulum-v5"))
    r["reference"] = {"solved": 950.0, "max": 1000.0}
    f.write_text(json.dumps(r) + "\n" + line("sac", 0, 40.0, task="Acrobot-like-v0") + "\n")
    md = gt.table_md(gt.rows(gt.read_runs([f])))
    assert "| InvertedPendulum-v5 | pdsrl |" in md and "solved 950, max 1000 | no (>= 950) |" in md
    other = next(r for r in md.splitlines() if "Acrobot-like-v0" in r)
    assert other.endswith("| — |")  # no goal known for that task and no --goal: no verdict


def test_cli_refuses_a_missing_file_or_a_foreign_line_in_one_line(tmp_path, capsys):
    assert gt.main([str(tmp_path / "nope.jsonl")]) == 2
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"final_return": 1}\n')
    assert gt.main([str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "nope.jsonl" in err[0] and "bad.jsonl:1" in err[1]
