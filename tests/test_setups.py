"""The two setups (configs/setup/): each switch of ``setup=authors`` alone, and the composed setup itself."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from agent_cfg import load_cfg  # tests/agent_cfg.py
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import Bounded

import nav  # noqa: F401  (registers the config resolvers)
from nav.agents import env_action_spec, make_agent, refresh_target_policy, target_eval_policy
from nav.envs.sim import DT, NavSim
from nav.resources import config_dir
from nav.train import validate_cfg

CLIP_BOX = Bounded(torch.tensor([-0.1, -1.5]), torch.tensor([0.12, 1.5]), shape=(2,))


def compose_train(*overrides):
    with initialize_config_dir(str(config_dir()), version_base=None):
        return compose("train", overrides=list(overrides))


def step_from(sim, action, pose=(0.0, 0.0, 0.0)):
    """(v, w) the sim applied for ``action`` from ``pose``, read back from the exact unicycle step."""
    sim.reset(start_pose=np.array([pose]), target=np.array([[1.5, 1.5]]))
    sim.step(np.array([action], dtype=np.float64))
    x, _, yaw = sim.pose[0]
    w, h = yaw / DT, yaw / 2  # the chord runs along the mid-arc heading h, its length v dt sin(h) / h
    chord = x / np.cos(h)
    v = chord / DT if abs(h) < 1e-12 else chord * h / np.sin(h) / DT
    return float(v), float(w)


# ------------------------------------------------------------------------------------------ c: action interface
def test_clip_reads_the_action_as_m_per_s_and_clips_it():
    sim = NavSim("s1", 1, seed=0, action_map="clip", v_range=(-0.1, 0.12), w_range=(-1.5, 1.5))
    v, w = step_from(sim, [0.5, 0.0])
    assert v == pytest.approx(0.12)  # 0.5 m/s is above the bound: full speed
    assert w == pytest.approx(0.0, abs=1e-12)
    v, w = step_from(sim, [0.05, 0.7])
    assert (v, w) == (pytest.approx(0.05), pytest.approx(0.7))  # inside the bounds: used as it is
    v, _ = step_from(sim, [-0.9, 0.0])
    assert v == pytest.approx(-0.1)
    _, w = step_from(sim, [0.0, 1.8])  # noise can push w past tanh's +-1, up to the clip's +-1.5
    assert w == pytest.approx(1.5)


def test_affine_maps_the_unit_box_onto_the_ranges_as_before():
    sim = NavSim("s1", 1, seed=0)  # action_map="affine", v (-0.12, 0.15), w (-1, 1)
    v, w = step_from(sim, [0.5, 0.0])
    assert v == pytest.approx(-0.12 + 0.75 * 0.27)
    assert w == pytest.approx(0.0, abs=1e-12)
    v, w = step_from(sim, [1.0, -1.0])
    assert (v, w) == (pytest.approx(0.15), pytest.approx(-1.0))


def test_env_action_spec_is_the_physical_box_under_clip():
    cfg = compose_train("setup=authors")
    spec = env_action_spec(cfg)
    torch.testing.assert_close(spec.space.low, torch.tensor([-0.1, -1.5]))
    torch.testing.assert_close(spec.space.high, torch.tensor([0.12, 1.5]))
    spec = env_action_spec(compose_train("setup=paper"))
    torch.testing.assert_close(spec.space.low, -torch.ones(2))


@pytest.mark.parametrize("algo", ["ddpg", "pddrl"])
@torch.no_grad()
def test_ou_noise_is_added_in_action_units_then_clipped(algo):
    """The same OU draw lands on the same action in both maps (it is added to the actor's tanh output in either);
    under clip the explored action, which the replay stores, lies in the physical box."""
    obs = torch.rand(4096, 26) * 2
    out = {}
    for name, spec in (("affine", Bounded(-torch.ones(2), torch.ones(2), (2,))), ("clip", CLIP_BOX)):
        agent = make_agent(load_cfg(algo, hidden=[16, 16], **{"env.action_map": name}), spec)
        torch.manual_seed(0)
        for p in agent.policy_eval.parameters():
            torch.nn.init.normal_(p, std=0.01)
        td = TensorDict({"observation": obs, "is_init": torch.ones(4096, 1, dtype=torch.bool)}, [4096])
        mu = agent.policy_eval(td.clone())["action"]
        torch.manual_seed(1)
        a = agent.policy_explore(td)["action"]
        inside = (a > spec.space.low) & (a < spec.space.high)  # not clipped by the box
        out[name] = a - mu, a, inside
    noise_affine, _, inside_affine = out["affine"]
    noise_clip, explored, inside_clip = out["clip"]
    free = inside_affine & inside_clip
    assert free[:, 1].float().mean() > 0.8 and free[:, 0].float().mean() > 0.1
    torch.testing.assert_close(noise_clip[free], noise_affine[free])
    assert 0.25 < float(noise_affine[:, 1].std()) < 0.35  # sigma 0.3 at the first step, in action units
    assert bool(CLIP_BOX.is_in(explored))
    assert float((explored[:, 0] == 0.12).float().mean()) > 0.3  # most of the linear noise drives at full speed


def test_sac_samples_are_tanh_in_physical_units_clipped_to_the_box():
    agent = make_agent(load_cfg("sac", hidden=[16, 16], **{"env.action_map": "clip"}), CLIP_BOX)
    td = TensorDict({"observation": torch.rand(2048, 26)}, [2048])
    a = agent.policy_explore(td)["action"]
    assert bool(CLIP_BOX.is_in(a))
    assert float((a[:, 0] == 0.12).float().mean()) > 0.2  # tanh samples above 0.12 m/s: clipped, not rescaled
    assert float(a[:, 1].detach().abs().max()) > 0.5  # w keeps tanh's own scale (not squeezed into [-0.1, 0.12])


# ------------------------------------------------------------------------------------------ d: bootstrap discount
@pytest.mark.parametrize("algo", ["ddpg", "sac", "pddrl", "pdsrl"])
def test_five_step_target_bootstraps_with_gamma_or_gamma_to_the_k(algo):
    """A hand-made 5-step transition, r = 1, with Q' forced to the constant 10 (last critic layer: weight 0, bias
    10): gamma_n gives 1 + 0.99^5 * 10, gamma gives 1 + 0.99 * 10 (the authors' DDPG / DSAC)."""
    B, r, c, g = 4, 1.0, 10.0, 0.99
    td = TensorDict({
        "observation": torch.randn(B, 26), "action": torch.rand(B, 2) * 2 - 1,
        "steps_to_next_obs": torch.full((B, 1), 5),
        "next": {"observation": torch.randn(B, 26), "reward": torch.full((B, 1), r),
                 "terminated": torch.zeros(B, 1, dtype=torch.bool), "truncated": torch.zeros(B, 1, dtype=torch.bool),
                 "done": torch.zeros(B, 1, dtype=torch.bool)}}, [B])
    for bootstrap, want in (("gamma_n", r + g ** 5 * c), ("gamma", r + g * c)):
        agent = make_agent(load_cfg(algo, hidden=[16, 16], bootstrap=bootstrap, fixed_alpha=True, alpha_init=1e-9),
                           Bounded(-torch.ones(2), torch.ones(2), (2,)))
        loss = agent.loss_module
        if algo == "pddrl":  # the categorical target's mean: the projection keeps it exactly inside the support
            from nav.losses.common import bootstrap_discount

            _, d = bootstrap_discount(loss, td)
            torch.testing.assert_close(r + d * c, torch.full((B, 1), want))
            continue
        params = loss.target_value_network_params if algo == "ddpg" else loss.target_qvalue_network_params
        with torch.no_grad():
            leaves = [k for k in params.keys(True, True) if k[-1] in ("weight", "bias")]
            last_w, last_b = sorted(k for k in leaves if k[-1] == "weight")[-1], sorted(
                k for k in leaves if k[-1] == "bias")[-1]
            params.get(last_w).data.zero_()
            params.get(last_b).data.fill_(c)
        if algo == "ddpg":
            y = loss.value_estimator.value_estimate(td.clone(), target_params=loss._cached_target_params)
        elif algo == "sac":
            y = loss._compute_target_v2(td.clone())
        else:
            y = loss.quantile_target(td.clone())
        torch.testing.assert_close(y.reshape(B, -1), torch.full_like(y.reshape(B, -1), want), atol=1e-4, rtol=1e-5)


def test_bootstrap_is_validated():
    with pytest.raises(ValueError, match="agent.bootstrap='gamma5'"):
        make_agent(load_cfg("ddpg", hidden=[8], bootstrap="gamma5"), Bounded(-torch.ones(2), torch.ones(2), (2,)))


# ------------------------------------------------------------------------------------------ b: goals, a: collisions
def test_goals_without_rejection_are_uniform_over_the_whole_region():
    n = 4000
    free = NavSim("s2", 1, seed=3)
    raw = NavSim("s2", 1, seed=3, goal_rejection=False)
    start = np.zeros((n, 2))
    g_free, g_raw = free.sample_goals(start), raw.sample_goals(start)
    sc = free.scenario
    assert (sc.distance_to_obstacles(g_free) >= free.goal_clearance).all()
    near = sc.distance_to_obstacles(g_raw) < free.goal_clearance
    assert 0.05 < near.mean() < 0.6  # obstacles and walls are not avoided
    xmin, xmax, ymin, ymax = sc.goal_region
    assert g_raw[:, 0].min() >= xmin and g_raw[:, 0].max() <= xmax and g_raw[:, 1].min() >= ymin
    # the same uniform stream: the draws are exactly the generator's, one per episode
    expect = np.random.default_rng(np.random.SeedSequence(3).spawn(2)[0]).uniform((xmin, ymin), (xmax, ymax), (n, 2))
    np.testing.assert_array_equal(g_raw, expect)
    assert (np.hypot(*g_free.T) >= free.goal_radius).all()  # rejection also keeps goals off the start


def test_lidar_only_collision_ignores_the_body_contact():
    """0.06 m from the east wall the 0.105 m body overlaps it; the lidar at the centre reads ~0.06 m, above a
    0.01 m collision range: only the body check calls it a collision."""
    pose, target = np.array([[1.85 - 0.06, 0.0, np.pi]]), np.array([[0.0, 0.0]])
    for body, want in ((True, 2), (False, 0)):
        sim = NavSim("s1", 1, seed=0, collision_range=0.01, body_collision=body)
        sim.reset(start_pose=pose, target=target)
        out = sim.step(np.array([[0.0, 0.0]]))  # affine [0, 0]: v = 0.015 m/s, away from the wall (yaw pi)
        assert int(out["outcome"][0, 0]) == want


# ------------------------------------------------------------------------------------------ g: no-hit lidar
def test_no_hit_range_replaces_readings_beyond_the_lidar_range():
    pose, target = np.array([[-1.5, -1.5, np.pi / 4]]), np.array([[1.5, 1.5]])  # beam 0 looks at the far corner
    obs = {}
    for nh in (None, 2.5):
        sim = NavSim("s1", 1, seed=0, no_hit_range=nh)
        sim.reset(start_pose=pose, target=target)
        obs[nh] = sim.step(np.array([[0.0, 0.0]]))["observation"][0, :24]
    raw = NavSim("s1", 1, seed=0).sensor(sim.pose.copy())[0][0]
    far = raw > 3.5
    assert far.any() and (~far).any()
    np.testing.assert_array_equal(obs[None][far], 3.5)
    np.testing.assert_array_equal(obs[2.5][far], 2.5)
    np.testing.assert_array_equal(obs[2.5][~far], obs[None][~far])
    with pytest.raises(ValueError, match="no_hit_range"):
        NavSim("s1", 1, no_hit_range=5.0)


# ------------------------------------------------------------------------------------------ e: initialisation
def test_authors_actor_init_starts_the_sac_actor_at_std_one():
    obs = torch.rand(512, 26) * 2
    for init, lo, hi in (("authors", 0.95, 1.05), ("default", 0.15, 0.3)):
        agent = make_agent(load_cfg("pdsrl", hidden=[64, 64], actor_init=init), Bounded(-torch.ones(2),
                                                                                         torch.ones(2), (2,)))
        loc, std = agent.policy_eval.module.actor_net(obs)
        assert lo < float(std.detach().mean()) < hi
        assert float(loc.abs().max()) < 0.05
    net = agent.policy_eval.module.actor_net.net
    make_agent(load_cfg("pdsrl", hidden=[64, 64], actor_init="authors"), Bounded(-torch.ones(2), torch.ones(2), (2,)))
    assert not torch.equal(net[0].bias, torch.full_like(net[0].bias, 0.1))  # default: torch's bias init
    authors = make_agent(load_cfg("sac", hidden=[64, 64], actor_init="authors"),
                         Bounded(-torch.ones(2), torch.ones(2), (2,))).policy_eval.module.actor_net.net
    torch.testing.assert_close(authors[0].bias, torch.full_like(authors[0].bias, 0.1))


# ------------------------------------------------------------------------------------------ i: target-actor evaluation
@pytest.mark.parametrize("algo", ["ddpg", "sac", "pddrl", "pdsrl"])
def test_target_actor_evaluation_reads_the_target_weights(algo):
    agent = make_agent(load_cfg(algo, hidden=[16, 16], target_actor=True), Bounded(-torch.ones(2), torch.ones(2), (2,)))
    policy = target_eval_policy(agent)
    td = TensorDict({"observation": torch.randn(32, 26)}, [32])
    torch.testing.assert_close(policy(td.clone())["action"], agent.policy_eval(td.clone())["action"])
    with torch.no_grad():  # move the online actor only: the target policy must not follow it ...
        for p in agent.loss_module.actor_network_params.values(True, True):
            p.add_(0.3)
    online = agent.policy_eval(td.clone())["action"]
    assert not torch.allclose(policy(td.clone())["action"], online)
    with torch.no_grad():  # ... until the target weights themselves change
        agent.loss_module.target_actor_network_params.data.update_(agent.loss_module.actor_network_params.data)
    refresh_target_policy(agent, policy)
    torch.testing.assert_close(policy(td.clone())["action"], online)
    assert set(policy.state_dict()) == set(agent.policy_eval.state_dict())  # snapshots load as a policy


def test_sac_family_without_target_actor_is_refused_for_target_evaluation():
    cfg = compose_train("agent=sac", "eval.actor=target", "agent.target_actor=false")
    with pytest.raises(ValueError, match="agent.target_actor=true"):
        validate_cfg(cfg)


# ------------------------------------------------------------------------------------------ the setups
def test_setup_authors_composes_to_the_authors_values():
    c = OmegaConf.to_container(compose_train("setup=authors", "agent=ddpg"), resolve=True)
    assert c["setup"]["name"] == "authors"
    e = c["env"]
    assert (e["goal_radius"], e["collision_range"], e["body_collision"]) == (0.35, 0.18, False)
    assert (e["after_goal"], e["goal_rejection"]) == ("start", False)
    assert (e["action_map"], e["v_range"], e["w_max"], e["no_hit_range"]) == ("clip", [-0.1, 0.12], 1.5, 2.5)
    a = c["agent"]
    assert (a["n_steps"], a["bootstrap"], a["final_layer_init"], a["hidden"]) == (5, "gamma", None, [256, 256])
    assert (c["collector"]["init_random_frames"], c["optim"]["utd_ratio"]) == (0, 0.5)
    assert c["collector"]["total_frames"] == 60000  # S1: the paper's 30 000 updates at utd_ratio 0.5
    assert (c["eval"]["actor"], c["eval"]["final_both_actors"]) == ("target", True)
    bootstraps = {algo: OmegaConf.to_container(compose_train("setup=authors", f"agent={algo}"), resolve=True)
                  ["agent"]["bootstrap"] for algo in ("ddpg_p", "sac", "pddrl", "pdsrl_p")}
    assert bootstraps == {"ddpg_p": "gamma", "sac": "gamma_n", "pddrl": "gamma_n", "pdsrl_p": "gamma"}
    sac = OmegaConf.to_container(compose_train("setup=authors", "agent=pdsrl"), resolve=True)["agent"]
    assert (sac["actor_init"], sac["target_actor"], sac["next_action"]) == ("authors", True, "target")
    validate_cfg(compose_train("setup=authors", "agent=sac_p"))


@pytest.mark.parametrize("agent", ["ddpg", "sac_p", "pddrl", "pdsrl_p"])
def test_setup_authors_fixed_is_the_study_fixed_cell(agent):
    """authors_fixed = setup=authors with the two bugs fixed (experiments/setup_study.py's ``fixed`` overrides)."""
    from experiments.setup_study import overrides

    fixed = OmegaConf.to_container(compose_train("setup=authors_fixed", f"agent={agent}"), resolve=True)
    cell = OmegaConf.to_container(compose_train(*overrides("fixed", agent), f"agent={agent}"), resolve=True)
    assert (fixed["agent"]["bootstrap"], fixed["env"]["goal_rejection"]) == ("gamma_n", True)
    assert fixed["setup"]["name"] == "authors_fixed" and fixed["env"]["action_map"] == "clip"
    for c in (fixed, cell):
        del c["setup"]
    assert fixed == cell
    validate_cfg(compose_train("setup=authors_fixed", f"agent={agent}"))


def test_setup_authors_fixed_is_the_default_and_paper_keeps_the_printed_settings():
    default, fixed, paper = (OmegaConf.to_container(compose_train(*o), resolve=True)
                             for o in ((), ("setup=authors_fixed",), ("setup=paper",)))
    assert default == fixed and default["env"]["goal_radius"] == 0.35
    assert default["collector"]["total_frames"] == 60000 and default["agent"]["bootstrap"] == "gamma_n"
    assert paper["setup"]["name"] == "paper" and paper["env"]["action_map"] == "affine"
    assert paper["env"]["goal_radius"] == 0.25 and paper["collector"]["total_frames"] == 30000


def test_final_best_follows_the_periodic_evaluations_under_authors():
    """setup=authors evaluates the best periodic snapshot when there is one; without periodic evaluations it skips
    it instead of refusing the run. Asked for explicitly, the impossible combination is still refused."""
    assert compose_train("setup=authors").eval.final_best is True
    for off in ("eval.every_frames=0", "eval.keep_policies=none"):
        cfg = compose_train("setup=authors", off)
        assert cfg.eval.final_best is False
        validate_cfg(cfg)
    with pytest.raises(ValueError, match="eval.final_best=true"):
        validate_cfg(compose_train("setup=paper", "eval.final_best=true", "eval.every_frames=0"))


def test_a_factor_switches_back_alone():
    c = OmegaConf.to_container(compose_train("setup=authors", "env.action_map=affine"), resolve=True)
    assert c["env"]["action_map"] == "affine" and c["env"]["goal_radius"] == 0.35


@pytest.mark.parametrize("override, key", [("setup=nope", "setup"), ("env.action_map=scale", "env.action_map"),
                                           ("agent.bootstrap=gamma5", "agent.bootstrap")])
def test_bad_setup_input_fails_before_anything_starts(tmp_path, override, key):
    run = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "nav.train", override, f"hydra.run.dir={run}", "progress=false"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if not ln.startswith("nav.train: (add --debug")]
    assert len(lines) == 1 and key in lines[0]  # one line naming the key
    assert not run.exists()  # nothing left behind
