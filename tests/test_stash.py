"""nav.sweep.stash: a stopped run packed small and restored whole (the same checkpoint, replay rows and priorities)."""

from __future__ import annotations

import lzma

import pytest
import torch
from test_replay import per_with_rows

from nav.checkpoint import FORMAT, CheckpointError, atomic_save, load_checkpoint
from nav.sweep.stash import PACKED, restore_run, stash_run


def stopped_run(tmp_path, full_replay: bool):
    """A run dir as a stopped training leaves it; the replay state full (an older checkpoint) or packed."""
    from nav.replay import replay_state

    torch.manual_seed(0)
    rb = per_with_rows(n=300, capacity=1000)
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("agent: {name: ddpg_p}\n")
    (run / "metrics.csv").write_text("frames,loss_value\n100,1.0\n")
    (run / "eval_100").mkdir()
    (run / "eval_100" / "summary.json").write_text("{}")
    (run / "eval_100" / "eval.rrd").write_bytes(b"x" * 1000)
    w = torch.nn.Linear(4, 4).state_dict()
    ckpt = {"format": FORMAT, "agent": "ddpg_p", "frames": 300, "state": {"loss": w, "optim": {}},
            "replay": rb.state_dict() if full_replay else replay_state(rb)}
    atomic_save(ckpt, run / "checkpoints" / "last.pt")
    return run, rb, w


@pytest.mark.parametrize("full_replay", [False, True])
def test_stash_and_restore_give_back_the_same_checkpoint(tmp_path, full_replay):
    from test_replay import replay_cfg

    from nav.replay import load_replay_state, make_replay_buffer

    run, rb, w = stopped_run(tmp_path, full_replay)
    size = stash_run(run, tmp_path / "stash" / "run")
    packed = tmp_path / "stash" / "run"
    assert (packed / PACKED).is_file() and (packed / "metrics.csv").is_file()
    assert (packed / "eval_100" / "summary.json").is_file() and not (packed / "eval_100" / "eval.rrd").exists()
    assert not (packed / "checkpoints").exists() and not (packed / "last.pt").exists()
    assert size < (run / "checkpoints" / "last.pt").stat().st_size
    new = tmp_path / "machine2" / "run"
    assert restore_run(packed, new)
    assert (new / "metrics.csv").read_text() == (run / "metrics.csv").read_text()
    assert not (new / PACKED).exists()  # the restored run gets its checkpoint, not a copy of the pack
    ck = load_checkpoint(new / "checkpoints" / "last.pt")
    assert ck["frames"] == 300 and all(torch.equal(ck["state"]["loss"][k], w[k]) for k in w)
    rb2 = make_replay_buffer(replay_cfg(size=1000, prioritized=True), batch_size=32)
    load_replay_state(rb2, ck["replay"], capacity=1000)
    n = len(rb)
    assert len(rb2) == n and (rb2[:n] == rb[:n]).all()
    idx = torch.arange(n)
    assert torch.equal(torch.as_tensor(rb2.sampler._sum_tree[idx]), torch.as_tensor(rb.sampler._sum_tree[idx]))
    # a run this machine already has is never overwritten by a pack
    assert not restore_run(packed, new)


def test_a_damaged_pack_is_refused_by_name(tmp_path):
    run, _, _ = stopped_run(tmp_path, full_replay=False)
    packed = tmp_path / "stash" / "run"
    stash_run(run, packed)
    raw = bytearray(lzma.decompress((packed / PACKED).read_bytes()))
    raw[len(raw) // 2] ^= 0xFF
    (packed / PACKED).write_bytes(lzma.compress(bytes(raw)))
    with pytest.raises(CheckpointError, match="checksum"):
        restore_run(packed, tmp_path / "machine2" / "run")
    assert not list((tmp_path / "machine2" / "run" / "checkpoints").iterdir())  # no checkpoint, no temporary file


def test_a_second_stash_replaces_the_first(tmp_path):
    run, _, _ = stopped_run(tmp_path, full_replay=False)
    packed = tmp_path / "stash" / "run"
    stash_run(run, packed)
    (run / "metrics.csv").write_text("frames,loss_value\n100,1.0\n200,0.5\n")
    stash_run(run, packed)
    assert "200" in (packed / "metrics.csv").read_text()
    assert sorted(p.name for p in packed.parent.iterdir()) == ["run"]  # no .new / .old left behind


def test_the_pack_stores_next_observations_as_references_and_restores_them_exactly(tmp_path):
    """The packed replay keeps a row reference for every next observation that is some row's observation, and
    the rows themselves only where none is (the n-step windows still open at the end of the data)."""
    from nav.sweep.stash import MISSING, REF, dedup_next_observation, restore_next_observation

    run, rb, _ = stopped_run(tmp_path, full_replay=False)
    stash_run(run, tmp_path / "stash" / "run")
    raw = lzma.decompress((tmp_path / "stash" / "run" / PACKED).read_bytes())
    (tmp_path / "p.pt").write_bytes(raw)
    flat = load_checkpoint(tmp_path / "p.pt")["replay"]["_storage"]["_storage"]
    assert "next.observation" not in flat
    ref, n = flat[REF], len(rb)
    obs, nxt = rb[:n]["observation"], rb[:n]["next", "observation"]
    hit = ref >= 0
    assert 0.8 * n < int(hit.sum()) < n  # most rows referenced, a few (each robot's last windows) stored
    assert torch.equal(obs[ref[hit].long()], nxt[hit]) and torch.equal(flat[MISSING], nxt[~hit])
    # restoring is exact (the size it saves needs real observations: 26 floats a row against a 4-byte reference)
    ck = load_checkpoint(run / "checkpoints" / "last.pt")
    back = restore_next_observation(dedup_next_observation(ck))["replay"]["_storage"]["_storage"]
    orig = ck["replay"]["_storage"]["_storage"]
    assert set(back) == set(orig) and all(torch.equal(back[k], orig[k]) for k in orig)
    assert back._metadata == orig._metadata


def test_a_pack_from_before_the_references_still_restores(tmp_path):
    """Packs committed before the packing format changed hold the checkpoint file as it was (next.observation rows, no references)."""
    run, rb, _ = stopped_run(tmp_path, full_replay=False)
    packed = tmp_path / "stash" / "run"
    stash_run(run, packed)
    (packed / PACKED).write_bytes(lzma.compress((run / "checkpoints" / "last.pt").read_bytes()))
    new = tmp_path / "machine2" / "run"
    assert restore_run(packed, new)
    flat = load_checkpoint(new / "checkpoints" / "last.pt")["replay"]["_storage"]["_storage"]
    n = len(rb)
    assert torch.equal(flat["next.observation"], rb[:n]["next", "observation"])
