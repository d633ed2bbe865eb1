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
