"""Replay: PER really is prioritized (the authors' DDPG-P was not), N-step per robot, beta schedule."""

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from nav.replay import NStepWriter, anneal_beta, make_replay_buffer

REPLAY = OmegaConf.load("configs/replay/uniform.yaml")


def replay_cfg(**over):
    return OmegaConf.merge(REPLAY, over)


def fill(rb, n=100):
    rb.extend(TensorDict({"x": torch.arange(n, dtype=torch.float32)}, [n]))


def frac_hot(rb, hot, draws=40):
    hits = total = 0
    for _ in range(draws):
        idx = rb.sample()["index"]
        hits += torch.isin(idx, hot).sum().item()
        total += idx.numel()
    return hits / total


def test_per_samples_follow_priorities():
    torch.manual_seed(0)
    rb = make_replay_buffer(replay_cfg(prioritized=True, alpha=1.0, beta=0.4), batch_size=256)
    fill(rb)
    hot = torch.arange(10)
    # a batch that saw large td errors on the first 10 transitions, small elsewhere
    batch = TensorDict({"index": torch.arange(100), "td_error": torch.full((100,), 0.01)}, [100])
    batch["td_error"][hot] = 10.0
    before = rb.sampler._sum_tree.query(0, 100)
    rb.update_tensordict_priority(batch)
    after = rb.sampler._sum_tree.query(0, 100)
    assert after != pytest.approx(before)
    # expected share of hot samples: 10 * 10 / (10 * 10 + 90 * 0.01) ~ 0.99 (eps is tiny)
    assert frac_hot(rb, hot) > 0.9
    # importance weights: rarely drawn (cold) samples get the larger weight
    s = rb.sample()
    w_hot = s["priority_weight"][torch.isin(s["index"], hot)]
    w_cold = s["priority_weight"][~torch.isin(s["index"], hot)]
    if len(w_cold):
        assert w_cold.min() > w_hot.max()


def test_uniform_ignores_td_error():
    torch.manual_seed(0)
    rb = make_replay_buffer(replay_cfg(prioritized=False), batch_size=256)
    fill(rb)
    assert frac_hot(rb, torch.arange(10)) == pytest.approx(0.1, abs=0.03)


@pytest.mark.parametrize("key,value", [("size", -1), ("size", 0), ("alpha", 1.5), ("eps", 0.0)])
def test_bad_replay_values_name_the_key(key, value):
    with pytest.raises(ValueError, match=f"replay.{key}"):
        make_replay_buffer(replay_cfg(**{key: value}), batch_size=4)


def test_beta_anneals_linearly_to_one():
    rb = make_replay_buffer(replay_cfg(prioritized=True, beta=0.4, beta_end=1.0), batch_size=4)
    assert anneal_beta(rb, replay_cfg(prioritized=True), 0, 1000) == pytest.approx(0.4)
    assert anneal_beta(rb, replay_cfg(prioritized=True), 500, 1000) == pytest.approx(0.7)
    assert rb.sampler.beta == pytest.approx(0.7)
    assert anneal_beta(rb, replay_cfg(prioritized=True), 2000, 1000) == pytest.approx(1.0)


def rollout(robots, T, t0=0, done_at=None):
    """[robots, T] transitions from time t0, reward = robot id * 10 + t, obs = robot id * 100 + t."""
    t = torch.arange(t0, t0 + T, dtype=torch.float32)
    r = torch.stack([i * 10 + t for i in range(robots)]).unsqueeze(-1)
    done = torch.zeros(robots, T, 1, dtype=torch.bool)
    if done_at is not None:
        done[0, done_at] = True
    obs = torch.stack([i * 100 + t for i in range(robots)]).unsqueeze(-1)
    return TensorDict(
        {"observation": obs, "next": {"observation": obs + 1, "reward": r, "done": done, "terminated": done.clone(),
                                       "truncated": torch.zeros_like(done)}},
        [robots, T],
    )


def test_nstep_writer_keeps_robots_apart_and_completes_across_batches():
    gamma, n = 0.5, 3
    rb = make_replay_buffer(replay_cfg(size=1000), batch_size=8)
    w = NStepWriter(rb, n, gamma)
    written = w.extend(rollout(2, 10))
    assert written == 2 * (10 - n)  # the last n frames per robot wait for the next batch
    written += w.extend(rollout(2, 10, t0=10))
    data = rb[:written]
    assert written == 2 * 20 - 2 * n
    # robot 1 at t = 8 straddles the two batches: reward 18 + .5 * 19 + .25 * 20 (robot 1's own rewards)
    row = (data["observation"].squeeze(-1) == 108).nonzero().squeeze()
    assert data["next", "reward"][row].item() == pytest.approx(18 + 0.5 * 19 + 0.25 * 20)
    assert data["steps_to_next_obs"][row].item() == n
    assert data["next", "observation"][row].item() == 108 + n


def test_nstep_stops_at_episode_end():
    gamma, n = 0.5, 3
    rb = make_replay_buffer(replay_cfg(size=1000), batch_size=8)
    w = NStepWriter(rb, n, gamma)
    k = w.extend(rollout(1, 10, done_at=4))
    data = rb[:k]
    row = (data["observation"].squeeze(-1) == 3).nonzero().squeeze()  # t = 3, episode ends after t = 4
    assert data["next", "reward"][row].item() == pytest.approx(3 + 0.5 * 4)
    assert data["steps_to_next_obs"][row].item() == 2
    assert bool(data["next", "terminated"][row])


@pytest.mark.parametrize("algo", ["ddpg", "sac", "pddrl", "pdsrl"])
def test_every_loss_reads_only_what_the_replay_stores(algo):
    """The writer drops every key outside REPLAY_KEYS: a loss that read one of them would find it missing."""
    from torchrl.data import Bounded

    from nav.agents import make_agent
    from nav.replay import REPLAY_KEYS
    from tests.agent_cfg import load_cfg

    loss = make_agent(load_cfg(algo), Bounded(-1.0, 1.0, shape=(2,))).loss_module
    # written on the sampled batch, not read from storage: PER's importance weight; DDPG's next action (its target
    # actor computes it, torchrl lists it among DDPGLoss.in_keys)
    not_stored = {"priority_weight", ("next", "action")}
    missing = set(loss.in_keys) - set(REPLAY_KEYS) - not_stored
    assert not missing, f"{algo} reads {missing}, which the replay does not store"


def test_writer_stores_only_the_replay_keys():
    rb = make_replay_buffer(replay_cfg(size=100), batch_size=4)
    data = rollout(2, 5)
    data["lidar"] = torch.zeros(2, 5, 24)
    data["next", "pose"] = torch.zeros(2, 5, 3)
    NStepWriter(rb, 1, 0.99).extend(data)
    stored = set(rb[:4].keys(include_nested=True, leaves_only=True))
    assert "lidar" not in stored and ("next", "pose") not in stored
    assert {"observation", ("next", "observation"), ("next", "reward"), ("next", "terminated")} <= stored


def per_with_rows(n=300, capacity=1000):
    """A PER buffer with n written rows (of capacity), some of whose priorities the learner has updated."""
    rb = make_replay_buffer(replay_cfg(size=capacity, prioritized=True), batch_size=32)
    w = NStepWriter(rb, 3, 0.9)
    for t0 in range(0, n // 2 + 3, 10):
        w.extend(rollout(2, 10, t0=t0))
    s = rb.sample()
    s["td_error"] = torch.rand(32) * 5
    rb.update_tensordict_priority(s)
    return rb


def test_replay_state_round_trip_samples_the_same_batches(tmp_path):
    """A checkpoint holds only the written rows (a LazyTensorStorage state holds all `size` rows); loading pads
    them back, so the resumed buffer has the same length, rows, priorities, cursor and draws."""
    import io

    from nav.replay import load_replay_state, replay_state

    torch.manual_seed(0)
    rb = per_with_rows()
    n = len(rb)
    state = replay_state(rb)
    assert {v.shape[0] for v in state["_storage"]["_storage"].values()} == {n}  # n = 302 of 1000 rows
    assert {v.shape[0] for v in rb.state_dict()["_storage"]["_storage"].values()} == {1000}
    saved = io.BytesIO()
    torch.save(state, saved)
    saved.seek(0)
    rb2 = make_replay_buffer(replay_cfg(size=1000, prioritized=True), batch_size=32)
    load_replay_state(rb2, torch.load(saved, weights_only=False), capacity=1000)
    assert len(rb2) == n
    assert (rb2[:n] == rb[:n]).all()
    import numpy as np  # torchrl's prioritized sampler draws with numpy's global RNG

    torch.manual_seed(1), np.random.seed(1)
    a = rb.sample()
    torch.manual_seed(1), np.random.seed(1)
    b = rb2.sample()
    assert torch.equal(a["index"], b["index"]) and torch.allclose(a["priority_weight"], b["priority_weight"])
    # the next write lands on the same row in both
    more = rollout(1, 4, t0=500).reshape(-1)
    assert torch.equal(rb.extend(more.clone()), rb2.extend(more.clone()))


def test_an_older_full_replay_state_loads_without_its_extra_keys():
    """Checkpoints written before the writer trimmed its keys (29 keys, all rows) resume into the trimmed layout,
    so the next extend (trimmed keys only) fits the storage."""
    from nav.replay import load_replay_state

    rb = make_replay_buffer(replay_cfg(size=200), batch_size=4)
    data = rollout(2, 20)
    data["lidar"] = torch.ones(2, 20, 24)
    rb.extend(data.reshape(-1))  # the old writer: everything the env returned
    rb2 = make_replay_buffer(replay_cfg(size=200), batch_size=4)
    load_replay_state(rb2, rb.state_dict(), capacity=200)
    assert len(rb2) == 40 and "lidar" not in rb2[:2].keys()
    NStepWriter(rb2, 1, 0.9).extend(rollout(2, 5))
    assert len(rb2) == 50


def test_a_replay_larger_than_the_buffer_is_refused():
    from nav.replay import load_replay_state, replay_state

    rb = per_with_rows(n=300, capacity=1000)
    with pytest.raises(ValueError, match="replay.size=100"):
        load_replay_state(make_replay_buffer(replay_cfg(size=100, prioritized=True), batch_size=4),
                          replay_state(rb), capacity=100)
