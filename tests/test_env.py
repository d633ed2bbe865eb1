"""Navigation env (docs/design.md §1-§2): lidar, collision, goal, time limit, kinematics, seeding, resets, knobs, specs."""

from __future__ import annotations

import math

import gymnasium
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import nav.envs  # noqa: F401  (registers the gymnasium ids)
from nav.envs import make_env
from nav.envs.knobs import train_env_knobs
from nav.envs.sim import DT, unicycle_step
from nav.resources import config_dir
from nav.scenarios import MJCF_DIR, SCENARIOS

HALF = 1.85  # S1/S2 free interior half-width (docs/design.md §3)


def action_for(env, v, w):
    """Inverse of the affine action scaling: the action in [-1, 1]^2 that commands (v, w)."""
    (v0, v1), (w0, w1) = env.sim.v_range, env.sim.w_range
    return [2 * (v - v0) / (v1 - v0) - 1, 2 * (w - w0) / (w1 - w0) - 1]


def act(env, v, w):
    return TensorDict({"action": torch.tensor([action_for(env, v, w)] * env.num_envs, dtype=torch.float32)},
                      batch_size=[env.num_envs])


def reset_at(env, pose, target):
    n = env.num_envs
    return env.reset(TensorDict({"start_pose": torch.tensor([pose] * n, dtype=torch.float32),
                                 "target": torch.tensor([target] * n, dtype=torch.float32)}, [n]))


def ray_box_walls(x, y, th):
    c, s = math.cos(th), math.sin(th)
    ts = []
    if c > 1e-12:
        ts.append((HALF - x) / c)
    if c < -1e-12:
        ts.append((-HALF - x) / c)
    if s > 1e-12:
        ts.append((HALF - y) / s)
    if s < -1e-12:
        ts.append((-HALF - y) / s)
    return min(ts)


def ray_circle(x, y, th, cx, cy, r):
    dx, dy = math.cos(th), math.sin(th)
    fx, fy = x - cx, y - cy
    b = fx * dx + fy * dy
    disc = b * b - (fx * fx + fy * fy - r * r)
    if disc < 0:
        return math.inf
    t = -b - math.sqrt(disc)
    return t if t > 0 else math.inf


def analytic_lidar(pose, cylinders=()):
    x, y, yaw = pose
    out = []
    for i in range(24):
        th = yaw + math.radians(15 * i)
        d = min([ray_box_walls(x, y, th)] + [ray_circle(x, y, th, cx, cy, r) for cx, cy, r in cylinders])
        out.append(min(max(d, 0.12), 3.5))
    return np.array(out)


S2_CYL = [(sx * 0.6, sy * 0.6, 0.25) for sx in (-1, 1) for sy in (-1, 1)]
POSES = [(0.0, 0.0, 0.0), (1.0, -0.2, 0.4), (-1.2, 1.0, -2.5), (1.5, 1.5, math.pi / 2), (0.0, -1.0, 3.0)]


@pytest.mark.parametrize("scenario,cyl", [("s1", ()), ("s2", S2_CYL)])
def test_lidar_matches_analytic(scenario, cyl):
    env = make_env(scenario, num_envs=len(POSES), seed=0)
    td = env.reset(TensorDict({"start_pose": torch.tensor(POSES), "target": torch.full((len(POSES), 2), 1.0)},
                              [len(POSES)]))
    for i, p in enumerate(POSES):
        np.testing.assert_allclose(td["lidar"][i].numpy(), analytic_lidar(p, cyl), atol=1e-2)
        np.testing.assert_allclose(td["observation"][i, :24].numpy(), td["lidar"][i].numpy())
    # beam 0 straight ahead, beam 6 (90 deg) to the left: at (1.5, 0, 0) the front wall is 0.35 m away
    td = reset_at(env, (1.5, 0.0, 0.0), (0.0, 0.0))
    assert td["lidar"][0, 0].item() == pytest.approx(0.35, abs=1e-4)
    assert td["lidar"][0, 6].item() == pytest.approx(HALF, abs=1e-4)
    assert td["lidar"][0, 12].item() == pytest.approx(3.35, abs=1e-4)


def test_rays_do_not_see_robot_and_sensor_is_at_pose():
    env = make_env("s1", num_envs=1, seed=0)
    td = reset_at(env, (0.0, 0.0, 0.3), (1.0, 1.0))
    assert td["lidar"].min().item() > 1.8  # the robot's own geoms (r = 0.105) are invisible
    # rollout sensor values == mj_forward at the same pose (sensors evaluated at the written pose)
    sensor = env.sim.sensor
    pose = np.array([[0.4, -0.7, 1.1], [-1.0, 1.2, -0.5]])
    raw, dist = sensor(pose)
    d = mujoco.MjData(sensor.model)
    for i in range(2):
        d.qpos[:] = pose[i]
        mujoco.mj_forward(sensor.model, d)
        np.testing.assert_allclose(np.where(np.isinf(raw[i]), -1, raw[i]), d.sensordata[sensor.lidar_idx], atol=1e-9)
        assert dist[i] == pytest.approx(d.sensordata[sensor.dist_idx].min(), abs=1e-9)
    # both backends (one rollout call / a loop of mj_kinematics + mj_sensorPos) give the same values
    poses = np.c_[np.random.default_rng(0).uniform(-1.7, 1.7, (12, 2)), np.linspace(-3, 3, 12)]
    np.testing.assert_allclose(sensor.sensordata(poses, "rollout"), sensor.sensordata(poses, "loop"), atol=1e-12)


def test_collision_by_lidar_rule():
    env = make_env("s1", num_envs=1, seed=0)
    reset_at(env, (HALF - 0.11, 0.0, 0.0), (0.0, 0.0))  # facing the east wall at 0.11 m
    out = env.step(act(env, 0.0, 0.0))["next"]
    assert out["outcome"].item() == 2 and out["reward"].item() == -20.0
    assert out["terminated"].item() and out["done"].item() and not out["truncated"].item()
    reset_at(env, (HALF - 0.13, 0.0, 0.0), (0.0, 0.0))
    out = env.step(act(env, 0.0, 0.0))["next"]
    assert out["outcome"].item() == 0 and out["reward"].item() == 0.0 and not out["done"].item()


def test_collision_by_body_contact():
    """With the lidar rule off (collision_range=0), body penetration alone is a collision."""
    env = make_env("s1", num_envs=2, seed=0, collision_range=0.0)
    env.reset(TensorDict({"start_pose": torch.tensor([[HALF - 0.11, 0.0, 1.0], [HALF - 0.09, 0.0, 1.0]]),
                          "target": torch.zeros(2, 2)}, [2]))
    out = env.step(act(env, 0.0, 0.0))["next"]
    assert out["outcome"][:, 0].tolist() == [0, 2]  # radius 0.105: 0.11 m is free, 0.09 m touches the wall


def test_goal_reward():
    env = make_env("s1", num_envs=1, seed=0)
    td = reset_at(env, (0.0, 0.0, 0.0), (0.27, 0.0))
    assert td["observation"][0, 24].item() == pytest.approx(0.27, abs=1e-6)
    assert td["observation"][0, 25].item() == pytest.approx(0.0, abs=1e-6)
    out = env.step(act(env, 0.15, 0.0))["next"]  # 0.03 m forward: 0.24 m < 0.25 m
    assert out["observation"][0, 24].item() == pytest.approx(0.24, abs=1e-6)
    assert out["outcome"].item() == 1 and out["reward"].item() == 200.0 and out["terminated"].item()


@pytest.mark.parametrize("preset, goal_at, collide_at", [("paper", 0.25, 0.12), ("authors", 0.35, 0.18)])
def test_env_preset_radii(preset, goal_at, collide_at):
    """configs/env/<preset>.yaml reaches the simulator: a goal registers just inside its goal radius and not just
    outside, a collision just inside its collision range and not just outside; every other knob is the paper's.
    Under setup=paper: every other setup sets the radii itself, after the env group."""
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose("train", overrides=[f"env={preset}", "setup=paper"])
        paper = compose("train", overrides=["setup=paper"])
    knobs = train_env_knobs(cfg)
    others = {k: v for k, v in train_env_knobs(paper).items() if k not in ("goal_radius", "collision_range")}
    assert {k: knobs[k] for k in others} == others
    env = make_env("s1", num_envs=4, seed=0, **{**knobs, "range_noise_std": 0.0})
    env.reset(TensorDict({  # robots 0-1 face the east wall at collide_at -+ 0.01 m, robots 2-3 their target at goal_at -+ 0.01
        "start_pose": torch.tensor([[HALF - collide_at + 0.01, 0, 0], [HALF - collide_at - 0.01, 0, 0],
                                    [0, 0, 0], [0, 0, 0]], dtype=torch.float32),
        "target": torch.tensor([[0, 0], [0, 0], [goal_at - 0.01, 0], [goal_at + 0.01, 0]], dtype=torch.float32)}, [4]))
    out = env.step(act(env, 0.0, 0.0))["next"]
    assert out["outcome"][:, 0].tolist() == [2, 0, 1, 0]


def test_heading_error_sign():
    env = make_env("s1", num_envs=2, seed=0)
    td = env.reset(TensorDict({"start_pose": torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0]]),
                               "target": torch.tensor([[0.0, 1.0], [-1.0, -0.1]])}, [2]))
    assert td["observation"][0, 25].item() == pytest.approx(math.pi / 2, abs=1e-6)  # left = positive
    expected = math.atan2(-0.1, -1.0) - 3.0 + 2 * math.pi
    expected = math.atan2(math.sin(expected), math.cos(expected))
    assert td["observation"][1, 25].item() == pytest.approx(expected, abs=1e-6)
    assert abs(td["observation"][1, 25].item()) <= math.pi


def test_timeout_at_max_steps():
    env = make_env("s1", num_envs=1, seed=0)
    reset_at(env, (0.0, 0.0, 0.0), (1.5, 1.5))
    a = act(env, 0.0, 0.0)
    for _ in range(499):
        out = env.step(a.clone())["next"]
        assert out["outcome"].item() == 0 and not out["done"].item()
    out = env.step(a.clone())["next"]
    assert out["truncated"].item() and not out["terminated"].item() and out["done"].item()
    assert out["outcome"].item() == 3 and out["reward"].item() == 0.0


@pytest.mark.parametrize("v,w", [(0.15, 0.0), (0.1, 0.7), (-0.12, -1.0), (0.05, 0.3)])
def test_kinematics_exact(v, w):
    env = make_env("s1", num_envs=1, seed=0)
    x0, y0, yaw0 = -1.0, -0.5, 0.3
    reset_at(env, (x0, y0, yaw0), (1.5, 1.5))
    k = 12
    for _ in range(k):
        out = env.step(act(env, v, w))["next"]
    T = k * DT
    if w == 0:
        x, y = x0 + v * T * math.cos(yaw0), y0 + v * T * math.sin(yaw0)
    else:
        x = x0 + v / w * (math.sin(yaw0 + w * T) - math.sin(yaw0))
        y = y0 - v / w * (math.cos(yaw0 + w * T) - math.cos(yaw0))
    yaw = math.atan2(math.sin(yaw0 + w * T), math.cos(yaw0 + w * T))
    assert env.sim.pose[0, :2] == pytest.approx((x, y), abs=1e-3)
    assert out["pose"][0, :2].tolist() == pytest.approx((x, y), abs=1e-3)
    assert out["pose"][0, 2].item() == pytest.approx(yaw, abs=1e-4)


def test_unicycle_step_batched():
    pose = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 1.0]])
    out = unicycle_step(pose, np.array([0.1, 0.1]), np.array([0.0, math.pi / 2]), dt=1.0)
    assert out[0] == pytest.approx([0.1, 0.0, 0.0])
    # quarter circle of radius v/w = 0.2/pi starting at heading 1 rad
    r = 0.1 / (math.pi / 2)
    assert out[1, :2] == pytest.approx([1.0 + r * (math.sin(1 + math.pi / 2) - math.sin(1)),
                                        2.0 - r * (math.cos(1 + math.pi / 2) - math.cos(1))])


def _run(env, steps=30, seed=0):
    g = torch.Generator().manual_seed(seed)
    tds = [env.reset()]
    for _ in range(steps):
        a = torch.rand(env.num_envs, 2, generator=g) * 2 - 1
        tds.append(env.step(TensorDict({"action": a}, [env.num_envs]))["next"].clone())
    return tds


def test_same_seed_same_goals_and_observations():
    knobs = {"range_noise_std": 0.02, "beam_dropout": 0.1}
    a, b = make_env("s2", 4, seed=7, **knobs), make_env("s2", 4, seed=7, **knobs)
    c = make_env("s2", 4, seed=8, **knobs)
    ra, rb, rc = _run(a), _run(b), _run(c)
    for x, y in zip(ra, rb, strict=True):
        assert torch.equal(x["observation"], y["observation"]) and torch.equal(x["target"], y["target"])
    assert not torch.equal(ra[0]["target"], rc[0]["target"])
    # successive resets draw new goals; re-seeding replays them
    a.set_seed(3)
    g1 = [a.reset()["target"].clone() for _ in range(3)]
    a.set_seed(3)
    g2 = [a.reset()["target"].clone() for _ in range(3)]
    assert all(torch.equal(p, q) for p, q in zip(g1, g2, strict=True)) and not torch.equal(g1[0], g1[1])


def test_partial_reset_touches_only_done_robots():
    env = make_env("s2", num_envs=4, seed=0)
    env.reset()
    for _ in range(5):
        td = env.step(TensorDict({"action": torch.rand(4, 2) * 2 - 1}, [4]))["next"]
    before = td.clone()
    steps_before = env.sim.steps.copy()
    mask = torch.tensor([[False], [True], [False], [False]])
    reset_td = td.clone()
    reset_td["_reset"] = mask
    out = env.reset(reset_td)
    keep = [0, 2, 3]
    for k in ("observation", "pose", "target", "lidar"):
        assert torch.equal(out[k][keep], before[k][keep])
    assert env.sim.steps[keep].tolist() == steps_before[keep].tolist() and env.sim.steps[1] == 0
    assert out["pose"][1].tolist() == pytest.approx(list(env.scenario.start_pose), abs=1e-6)
    assert not torch.equal(out["target"][1], before["target"][1])


def test_auto_reset_in_rollout():
    env = make_env("s1", num_envs=3, seed=1, max_steps=7)
    r = env.rollout(20, break_when_any_done=False)
    assert r.batch_size == torch.Size([3, 20])
    done = r["next", "done"][..., 0]
    assert done.sum() >= 3 and (r["next", "outcome"][..., 0][done] > 0).all()
    # the step after every episode end starts from the start pose again, with a fresh goal
    for i, t in torch.nonzero(done[:, :-1]).tolist():
        assert r["pose"][i, t + 1].tolist() == pytest.approx(list(env.scenario.start_pose), abs=1e-6)
        assert not torch.equal(r["target"][i, t + 1], r["target"][i, t])


def _drive(env, fast: bool, steps: int, extra: bool):
    """Random-action rollout through NavEnv's fast step_and_maybe_reset or TorchRL's generic one."""
    from torchrl.envs import EnvBase

    n = env.num_envs
    td, g, out = env.reset(), torch.Generator().manual_seed(1), []
    for _ in range(steps):
        td["action"] = torch.rand(n, 2, generator=g) * 2 - 1
        td["action"][:, 0] = td["action"][:, 0].abs()  # mostly forward: collisions and goals, not only time-outs
        if extra:  # an entry the env does not know (e.g. a policy output): carried over like step_mdp does
            td["policy_out"] = torch.randn(n, 3, generator=g)
        step = env._step_and_maybe_reset if fast else lambda t: EnvBase._step_and_maybe_reset(env, t)
        stepped, td = step(td)
        out.append((stepped.clone(), td.clone()))
    return out


@pytest.mark.parametrize("knobs", [{}, {"range_noise_std": 0.05, "beam_dropout": 0.1, "action_delay": 2,
                                        "velocity_scale": 0.8, "after_goal": "stay"}])
@pytest.mark.parametrize("max_steps", [9, 60])  # 9: every robot times out at once (a full reset), often
def test_fast_step_and_maybe_reset_equals_generic(knobs, max_steps):
    """The fast path (one numpy pass, cached start reading) is TorchRL's generic step + step_mdp + partial reset,
    key for key and value for value, over goals, collisions and time-outs, with the knobs' random draws."""
    ends, partial = 0, 0
    for extra in (False, True):
        fast = _drive(make_env("s2", 8, seed=3, max_steps=max_steps, **knobs), True, 150, extra)
        slow = _drive(make_env("s2", 8, seed=3, max_steps=max_steps, **knobs), False, 150, extra)
        for (s1, r1), (s2, r2) in zip(fast, slow, strict=True):
            assert set(s1.keys(True, True)) == set(s2.keys(True, True))
            assert set(r1.keys(True, True)) == set(r2.keys(True, True))
            assert (s1 == s2).all() and (r1 == r2).all()
        ends += sum(int(s["next", "done"].sum()) for s, _ in fast)
        partial += sum(0 < int(s["next", "done"].sum()) < 8 for s, _ in fast)
    assert ends >= 10 and partial >= 2  # the comparison covered many resets, partial ones included


@pytest.mark.parametrize("fast", [True, False])
def test_after_goal_stay(fast):
    """after_goal="stay": a goal starts the next episode where the robot stands, towards a fresh goal; a collision
    still goes back to the start pose (both through the fast and the generic step_and_maybe_reset)."""
    from torchrl.envs import EnvBase

    env = make_env("s1", num_envs=2, seed=0, after_goal="stay")
    td = env.reset(TensorDict({"start_pose": torch.tensor([[0.0, 0.0, 0.0], [1.6, 0.0, 0.0]]),
                               "target": torch.tensor([[0.3, 0.0], [-1.0, 0.0]])}, [2]))
    step = env._step_and_maybe_reset if fast else lambda t: EnvBase._step_and_maybe_reset(env, t)
    ends = {}  # robot -> (its last step, the observation it starts from next)
    for _ in range(20):
        td["action"] = torch.tensor([action_for(env, 0.15, 0.0)] * 2, dtype=torch.float32)
        stepped, td = step(td)
        for i in torch.nonzero(stepped["next", "done"][:, 0]).flatten().tolist():
            ends.setdefault(i, (stepped[i].clone(), td[i].clone()))
    (s0, r0), (s1, r1) = ends[0], ends[1]
    assert s0["next", "outcome"].item() == 1 and s1["next", "outcome"].item() == 2  # goal; the wall
    assert r0["pose"].tolist() == pytest.approx(s0["next", "pose"].tolist())  # robot 0 stays at its goal
    assert not torch.equal(r0["target"], s0["next", "target"])  # with a new goal
    assert r0["observation"][24].item() == pytest.approx(float(torch.dist(r0["pose"][:2], r0["target"])), abs=1e-5)
    assert r1["pose"].tolist() == pytest.approx([0.0, 0.0, 0.0])  # the collision: back to the start pose
    with pytest.raises(ValueError, match="after_goal"):
        make_env("s1", after_goal="somewhere")


def test_reset_reading_at_start_is_mujocos():
    """Resets at the start pose use a reading computed once; it equals a fresh MuJoCo evaluation there."""
    env = make_env("s2", num_envs=3, seed=0)
    td = env.reset()
    start = np.tile(np.asarray(env.scenario.start_pose, dtype=np.float64), (3, 1))
    for backend in ("loop", "rollout"):
        raw, _ = env.sim.sensor(start, backend=backend)
        expect = np.clip(raw, env.range_min, env.range_max).astype(np.float32)
        assert np.array_equal(td["lidar"].numpy(), expect)
        assert np.array_equal(td["observation"][:, :24].numpy(), expect)


def test_rays_without_hit_read_range_max(tmp_path):
    """A beam that hits nothing (MuJoCo: -1) reads range_max and is no collision: here four short walls leave the
    arena's corners open, so the diagonal beams escape."""
    xml = tmp_path / "open.xml"
    walls = "".join(f'<geom name="w{i}" type="box" pos="{x} {y} 0.2" size="{hx} {hy} 0.2"/>' for i, (x, y, hx, hy)
                    in enumerate([(0, 1.1, 0.5, 0.05), (0, -1.1, 0.5, 0.05), (1.1, 0, 0.05, 0.5), (-1.1, 0, 0.05, 0.5)]))
    xml.write_text(f'<mujoco><include file="{MJCF_DIR / "robot.xml"}"/><worldbody>{walls}</worldbody></mujoco>')
    (tmp_path / "open.yaml").write_text("start_pose: [0, 0, 0]\ntargets: [[0.3, 0.3]]\ngoal_region: [-0.4, 0.4, -0.4, 0.4]\n")
    env = make_env(str(xml), num_envs=2, seed=0)
    assert env.sim.sensor(np.zeros((1, 3)))[0][0, 3] == np.inf  # beam 3 (45 deg) really hits nothing
    for td in (env.reset(), env.step(act(env, 0.0, 0.0))["next"]):
        assert td["lidar"][0, 0].item() == pytest.approx(1.05, abs=1e-4)  # beam 0 hits the wall face at x = 1.05
        assert td["lidar"][0, 3].item() == env.range_max
    assert not td["done"].any()


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_check_env_specs(scenario):
    check_env_specs(make_env(scenario, num_envs=1, seed=0))
    check_env_specs(make_env(scenario, num_envs=3, seed=0))


def test_env_attributes_and_specs():
    env = make_env("s3", num_envs=5, seed=0)
    assert env.batch_size == torch.Size([5]) and env.num_envs == 5
    assert env.range_min == 0.12 and env.range_max == 3.5
    np.testing.assert_allclose(env.beam_angles, np.deg2rad(15 * np.arange(24)))
    assert env.action_spec.shape == torch.Size([5, 2])
    assert (env.action_spec.space.low == -1).all() and (env.action_spec.space.high == 1).all()
    assert env.observation_spec["observation"].shape == torch.Size([5, 26])
    td = env.reset()
    assert td["outcome"].dtype == torch.int64 and td["observation"].dtype == torch.float32


@pytest.mark.parametrize("gid", ["nav/S1-v0", "nav/S2-v0", "nav/S3-v0", "nav/S4-v0", "nav/Extra-v0"])
def test_gymnasium(gid):
    env = gymnasium.make(gid)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (26,) and info["outcome"] == 0
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert obs.shape == (26,) and "outcome" in info and isinstance(r, float)


def test_gymnasium_action_space_follows_the_action_map():
    clip = gymnasium.make("nav/S1-v0", action_map="clip", v_range=(-0.1, 0.12), w_range=(-1.5, 1.5)).unwrapped
    np.testing.assert_allclose(clip.action_space.low, [-0.1, -1.5])
    np.testing.assert_allclose(clip.action_space.high, [0.12, 1.5])
    check_env(clip, skip_render_check=True)
    affine = gymnasium.make("nav/S1-v0").unwrapped
    assert (affine.action_space.low == -1).all() and (affine.action_space.high == 1).all()


def test_gymnasium_matches_torchrl_core():
    g = gymnasium.make("nav/S2-v0").unwrapped
    e = make_env("s2", num_envs=1, seed=0)
    obs_g, _ = g.reset(seed=0, options={"start_pose": (0.3, -0.2, 0.5), "target": (1.5, 1.5)})
    td = reset_at(e, (0.3, -0.2, 0.5), (1.5, 1.5))
    np.testing.assert_allclose(obs_g, td["observation"][0].numpy(), atol=1e-6)
    for a in ([0.5, -0.2], [1.0, 0.3]):
        obs_g, *_ = g.step(np.array(a, dtype=np.float32))
        out = e.step(TensorDict({"action": torch.tensor([a])}, [1]))["next"]
        np.testing.assert_allclose(obs_g, out["observation"][0].numpy(), atol=1e-6)


# ----------------------------------------------------------------------------- bad inputs
def test_bad_scenario_name():
    with pytest.raises(ValueError, match="'nowhere'"):
        make_env("nowhere")


def test_mjcf_without_robot(tmp_path):
    xml = tmp_path / "bare.xml"
    xml.write_text('<mujoco><worldbody><geom type="box" size="1 1 0.2"/></worldbody></mujoco>')
    (tmp_path / "bare.yaml").write_text("start_pose: [0, 0, 0]\ntargets: [[1, 1]]\ngoal_region: [0, 1, 0, 1]\n")
    with pytest.raises(ValueError, match="bare.xml.*robot"):
        make_env(str(xml))


def test_reset_target_or_start_in_obstacle():
    env = make_env("s2", num_envs=1, seed=0)
    with pytest.raises(ValueError, match=r"target \(0.6, 0.6\) is inside an obstacle"):
        reset_at(env, (0.0, 0.0, 0.0), (0.6, 0.6))
    with pytest.raises(ValueError, match=r"start_pose \(-0.6, 0.5\)"):
        reset_at(env, (-0.6, 0.5, 0.0), (1.5, 1.5))
    reset_at(env, (-0.6, 0.3, 0.0), (1.5, 1.5))  # 0.05 m from the cylinder: allowed (it is a collision)


def test_user_mjcf_env(tmp_path):
    xml = tmp_path / "mine.xml"
    walls = "".join(f'<geom name="w{i}" type="box" pos="{x} {y} 0.2" size="{hx} {hy} 0.2"/>' for i, (x, y, hx, hy)
                    in enumerate([(0, 1.075, 1.15, 0.075), (0, -1.075, 1.15, 0.075), (1.075, 0, 0.075, 1.15),
                                  (-1.075, 0, 0.075, 1.15)]))
    xml.write_text(f'<mujoco><include file="{MJCF_DIR / "robot.xml"}"/><worldbody>{walls}</worldbody></mujoco>')
    (tmp_path / "mine.yaml").write_text("start_pose: [0, 0, 0]\ntargets: [[0.5, 0.5]]\ngoal_region: [-0.7, 0.7, -0.7, 0.7]\n")
    env = make_env(str(xml), num_envs=2, seed=0)
    td = env.reset()
    assert td["lidar"][0, 0].item() == pytest.approx(1.0, abs=1e-4)
    check_env_specs(env)


# ----------------------------------------------------------------------------- realism knobs
def _static_ranges(env, steps=20):
    """Lidar readings of N robots standing still at the start pose (S1 origin: true ranges 1.85..2.62 m)."""
    reset_at(env, (0.0, 0.0, 0.0), (1.5, 1.5))
    out = [env.step(act(env, 0.0, 0.0))["next"]["lidar"].clone() for _ in range(steps)]
    return torch.stack(out).numpy()


def test_range_noise():
    clean = _static_ranges(make_env("s1", 16, seed=0))
    noisy = _static_ranges(make_env("s1", 16, seed=0, range_noise_std=0.05))
    again = _static_ranges(make_env("s1", 16, seed=0, range_noise_std=0.05))
    other = _static_ranges(make_env("s1", 16, seed=1, range_noise_std=0.05))
    diff = noisy - clean
    assert diff.std() == pytest.approx(0.05, rel=0.1) and abs(diff.mean()) < 0.005
    np.testing.assert_array_equal(noisy, again)
    assert not np.array_equal(noisy, other)


def test_beam_dropout():
    ranges = _static_ranges(make_env("s1", 16, seed=0, beam_dropout=0.3))
    frac = (ranges == 3.5).mean()  # no true range reaches 3.5 m here
    assert frac == pytest.approx(0.3, abs=0.03)
    np.testing.assert_array_equal(ranges, _static_ranges(make_env("s1", 16, seed=0, beam_dropout=0.3)))


def test_action_delay():
    k = 3
    seq = [(0.15, 0.0), (0.1, 1.0), (-0.05, -0.5), (0.12, 0.3), (0.0, 0.8), (0.15, -1.0), (0.07, 0.0)]
    delayed, plain = make_env("s1", 1, seed=0, action_delay=k), make_env("s1", 1, seed=0)
    reset_at(delayed, (0.0, 0.0, 0.0), (1.5, 1.5))
    reset_at(plain, (0.0, 0.0, 0.0), (1.5, 1.5))
    shifted = [(0.0, 0.0)] * k + seq[:-k]
    for cmd, cmd_plain in zip(seq, shifted, strict=True):
        a = delayed.step(act(delayed, *cmd))["next"]["pose"]
        b = plain.step(act(plain, *cmd_plain))["next"]["pose"]
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    assert delayed.sim.pose[0, 0] != 0.0
    # a reset clears the queue
    reset_at(delayed, (0.0, 0.0, 0.0), (1.5, 1.5))
    assert delayed.step(act(delayed, 0.1, 0.0))["next"]["pose"][0].tolist() == pytest.approx([0, 0, 0], abs=1e-7)


def test_velocity_scale():
    for v, w in [(0.15, 0.0), (0.1, 0.8)]:
        scaled, plain = make_env("s1", 1, seed=0, velocity_scale=0.8), make_env("s1", 1, seed=0)
        reset_at(scaled, (0.0, 0.0, 0.0), (1.5, 1.5))
        reset_at(plain, (0.0, 0.0, 0.0), (1.5, 1.5))
        a = scaled.step(act(scaled, v, w))["next"]["pose"][0].numpy()
        b = plain.step(act(plain, 0.8 * v, 0.8 * w))["next"]["pose"][0].numpy()
        np.testing.assert_allclose(a, b, atol=1e-7)
        assert a[2] == pytest.approx(0.8 * w * DT, abs=1e-6)
        if w == 0:  # straight line: the displacement scales exactly
            assert a[0] == pytest.approx(0.8 * v * DT, abs=1e-7)
