"""Prioritized replay end to end: ``nav.train.train()`` really sends the priorities back (docs/design.md §4, §7).

The authors' DDPG-P never called the priority update, so every transition kept the initial priority and
"prioritized" replay sampled uniformly (docs/design.md §7). These tests run a tiny ``agent=ddpg_p`` training and read
the sampler's priorities from the replay saved in ``checkpoints/last.pt``: after training they must differ
from the initial max priority. The second test removes the update (``update_tensordict_priority`` a no-op,
which is what deleting ``rb.update_tensordict_priority(sample)`` from nav/train.py does) and shows the same
check then fails, so the first test would catch that bug.

Like tests/test_train.py these start real collector worker processes (forkserver): a second or two each.
"""

from pathlib import Path

import pytest
import torch
from test_train import make_cfg  # the tiny budget of tests/test_train.py
from torchrl.data import TensorDictPrioritizedReplayBuffer

from nav.checkpoint import load_checkpoint
from nav.train import train

# no periodic evaluation (not what is tested here); last.pt keeps the replay (the default, stated anyway); the paper
# setup, whose DDPG-P has 1-step returns, so that every frame is one stored transition
PER_RUN = ["setup=paper", "agent=ddpg_p", "eval.every_frames=0", "checkpoint.save_replay=true"]



def saved_priorities(run_dir: Path) -> tuple[torch.Tensor, float]:
    """(tree priorities (p + eps)^alpha of every stored transition, the initial one (1 + eps)^alpha) from the
    replay state in last.pt. A new transition gets the sampler's max priority, 1.0 until an update raises it."""
    ckpt = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    replay = ckpt["replay"]
    assert replay is not None, "last.pt has no replay state (checkpoint.save_replay)"
    n = int(replay["_storage"]["_len"])
    assert n == ckpt["frames"] == 300  # n_steps = 1: every frame is stored
    sampler = replay["_sampler"]
    prios = torch.as_tensor(sampler["_sum_tree"][torch.arange(n)])
    initial = (1.0 + sampler["_eps"]) ** sampler["_alpha"]
    return prios, initial


def assert_priorities_were_updated(prios: torch.Tensor, initial: float, updates: int) -> None:
    """The learner sent |td_error| priorities back: most of the transitions it sampled no longer carry the
    initial priority, and the priorities differ from each other (so sampling is not uniform)."""
    assert updates > 0
    moved = ~torch.isclose(prios, torch.full_like(prios, initial), rtol=1e-6, atol=0.0)
    # 3 x 50 updates of 32 over 100-300 transitions: nearly all are drawn at least once (all 300 moved when
    # measured), and the ones written after the first update get its max priority, not the initial one
    assert moved.float().mean() > 0.3, f"only {int(moved.sum())}/{len(prios)} priorities ever updated"
    assert prios.std() > 1e-3 * prios.mean()


def test_ddpg_p_training_updates_the_replay_priorities(tmp_path):
    torch.manual_seed(0)
    summary = train(make_cfg(*PER_RUN), tmp_path)
    prios, initial = saved_priorities(tmp_path)
    assert_priorities_were_updated(prios, initial, summary["updates"])


def test_the_check_fails_when_the_priority_update_is_missing(tmp_path, monkeypatch):
    """The authors' DDPG-P bug, reproduced: priorities never sent -> every transition keeps the initial one,
    and ``assert_priorities_were_updated`` (the check of the test above) fails."""
    calls = []
    monkeypatch.setattr(TensorDictPrioritizedReplayBuffer, "update_tensordict_priority",
                        lambda self, data: calls.append(1))
    torch.manual_seed(0)
    summary = train(make_cfg(*PER_RUN), tmp_path)
    assert summary["updates"] > 0 and len(calls) == summary["updates"]  # train() did try, once per update
    prios, initial = saved_priorities(tmp_path)
    torch.testing.assert_close(prios, torch.full_like(prios, initial))
    with pytest.raises(AssertionError, match="priorities ever updated"):
        assert_priorities_were_updated(prios, initial, summary["updates"])
