"""Checkpoints: atomic writes, clear errors for missing / corrupt / foreign checkpoints."""

import pickle

import pytest
import torch
from omegaconf import OmegaConf

from nav.checkpoint import (
    CheckpointError,
    EvalPolicyKeeper,
    atomic_save,
    check_compatible,
    load_checkpoint,
    resolve_checkpoint_path,
)


def ckpt(agent="sac", algo="sac", scenario="s1"):
    return {"format": 1, "agent": agent, "algo": algo, "scenario": scenario, "state": {"w": torch.ones(3)}}


def test_atomic_save_replaces_and_leaves_no_temp(tmp_path):
    p = tmp_path / "checkpoints" / "last.pt"
    atomic_save(ckpt(), p)
    atomic_save({**ckpt(), "frames": 7}, p)
    assert load_checkpoint(p)["frames"] == 7
    assert sorted(x.name for x in p.parent.iterdir()) == ["last.pt"]


def test_failed_save_keeps_previous_checkpoint(tmp_path):
    p = tmp_path / "last.pt"
    atomic_save({**ckpt(), "frames": 1}, p)
    with pytest.raises((pickle.PicklingError, AttributeError)):
        atomic_save({**ckpt(), "bad": lambda: None}, p)  # lambdas do not pickle: the write fails midway
    assert load_checkpoint(p)["frames"] == 1
    assert [x.name for x in tmp_path.iterdir()] == ["last.pt"]  # no temp file left behind


def test_missing_and_corrupt_checkpoints_are_named(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt.*corrupt"):
        load_checkpoint(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": 1}, other)
    with pytest.raises(CheckpointError, match="not a nav checkpoint"):
        load_checkpoint(other)
    with pytest.raises(CheckpointError, match="no checkpoints"):
        resolve_checkpoint_path(tmp_path)


def test_run_dir_prefers_final(tmp_path):
    atomic_save(ckpt(), tmp_path / "checkpoints" / "last.pt")
    assert resolve_checkpoint_path(tmp_path).name == "last.pt"
    atomic_save(ckpt(), tmp_path / "checkpoints" / "final.pt")
    assert resolve_checkpoint_path(tmp_path).name == "final.pt"


@pytest.mark.parametrize("field,value", [("agent", "ddpg"), ("scenario", "s3")])
def test_checkpoint_from_another_agent_or_scenario_is_refused(field, value):
    cfg = OmegaConf.create({"agent": {"name": "sac", "algo": "sac"}, "scenario": {"name": "s1"}})
    check_compatible({**ckpt(), "path": "x.pt"}, cfg)
    with pytest.raises(CheckpointError, match=f"{field}='{value}'"):
        check_compatible({**ckpt(**{field: value}), "path": "x.pt"}, cfg)


def _result(frames, success):
    return {"frames": frames, "summary": {"success": success, "collision": 0.0, "timeout": 100.0 - success},
            "policy_state": {"w": torch.full((2,), float(frames))}}


def test_eval_policy_keeper_keeps_the_best_across_a_resume(tmp_path):
    """best.pt follows the highest success (a tie goes to the later evaluation); a keeper made on resume reads the
    best from best.pt, so a worse later evaluation does not replace it; "none" writes nothing; a bad mode is named."""
    header = {"agent": "sac", "algo": "sac", "scenario": "s1", "cfg": {}}
    keep = EvalPolicyKeeper(tmp_path, "best", header)
    for frames, success in ((5, 50.0), (10, 30.0), (15, 50.0), (20, 20.0)):
        keep(_result(frames, success))
    best = load_checkpoint(tmp_path / "eval_policies" / "best.pt")
    assert best["frames"] == 15 and best["eval"]["success"] == 50.0 and best["kind"] == "policy"
    assert torch.equal(best["state"]["policy"]["w"], torch.full((2,), 15.0))
    assert sorted(p.name for p in (tmp_path / "eval_policies").iterdir()) == ["best.pt"]  # "best": no frames_*.pt
    resumed = EvalPolicyKeeper(tmp_path, "all", header)
    resumed(_result(25, 40.0))
    assert load_checkpoint(tmp_path / "eval_policies" / "best.pt")["frames"] == 15
    assert load_checkpoint(tmp_path / "eval_policies" / "frames_000000025.pt")["eval"]["success"] == 40.0
    resumed(_result(30, 75.0))
    assert load_checkpoint(tmp_path / "eval_policies" / "best.pt")["frames"] == 30
    EvalPolicyKeeper(tmp_path / "none", "none", header)(_result(5, 100.0))
    assert not (tmp_path / "none").exists()
    with pytest.raises(ValueError, match="eval.keep_policies='some'"):
        EvalPolicyKeeper(tmp_path, "some", header)
