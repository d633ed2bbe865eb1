"""BBA (docs/design.md §5), both variants.

Table variant: sector logic on hand-made lidar arrays, the wall-follow table row by row, go-to-goal thresholds,
repeat-last memory, action scaling. Bug2 variant (the default): the m-line geometry, the leave rule, the
corridor hit test, the sub-beam bearing of the nearest boundary point, boundary following on a synthetic
ray-cast world (keeps its side along a wall, around a cylinder, through a concave corner), the per-robot
memory and its resets, the action box, the factory and its config; then the closed loop on the scenarios."""

import math
import pathlib

import numpy as np
import pytest
import torch
import yaml
from tensordict import TensorDict

from nav.bba import (
    BBAPolicy,
    Bug2Params,
    Bug2Policy,
    Bug2State,
    action_to_command,
    bba_command,
    bug2_step,
    command_to_action,
    corridor_clearance,
    follow_boundary_command,
    leave_condition,
    make_bba,
    mirror_scan,
    mline_signed_distance,
    nearest_boundary,
    on_mline,
    sectors_blocked,
    wall_follow_command,
)

FAR = 3.5


def scan(**near):
    """Lidar [1, 24] at max range except the given beams (index -> range)."""
    r = torch.full((1, 24), FAR)
    for k, v in near.items():
        r[0, int(k[1:])] = v
    return r


def step(lidar, heading=0.0, last=(0.0, 0.0), driving=False, **kw):
    cmd, drv = bba_command(lidar, torch.tensor([heading]), torch.tensor([last]), torch.tensor([driving]), **kw)
    return tuple(round(float(x), 6) for x in cmd[0]), bool(drv[0])


@pytest.mark.parametrize(
    "beams, expect",
    [
        ({}, (False, False, False)),
        ({"b19": 0.5}, (True, False, False)),  # beam -5: front-right only
        ({"b20": 0.53}, (True, False, False)),
        ({"b22": 0.5}, (True, True, False)),  # beam -2: in FR and F
        ({"b23": 0.5}, (False, True, False)),
        ({"b0": 0.5}, (False, True, False)),
        ({"b1": 0.5}, (False, True, True)),  # beam 1: in F and FL
        ({"b4": 0.5}, (False, False, True)),
        ({"b5": 0.1, "b18": 0.1, "b12": 0.1}, (False, False, False)),  # outside every sector
        ({"b0": 0.54}, (False, False, False)),  # threshold is strict: < 0.54 m
    ],
)
def test_sectors(beams, expect):
    fr, f, fl = sectors_blocked(scan(**beams))
    assert (bool(fr[0]), bool(f[0]), bool(fl[0])) == expect


@pytest.mark.parametrize(
    "fr, f, fl, expect",
    [
        (1, 0, 1, (0.1, -0.6)),
        (1, 1, 1, (0.0, -0.6)),
        (0, 1, 1, (0.05, -0.8)),
        (1, 1, 0, (0.05, -0.8)),
        (0, 0, 0, (0.1, 0.6)),
        (0, 0, 1, (0.075, -0.4)),
        (0, 1, 0, (0.0, -0.6)),
        (1, 0, 0, (0.1, 0.0)),
    ],
)
def test_wall_follow_table_rows(fr, f, fl, expect):
    cmd = wall_follow_command(torch.tensor([bool(fr)]), torch.tensor([bool(f)]), torch.tensor([bool(fl)]))
    assert cmd[0].tolist() == pytest.approx(expect)


@pytest.mark.parametrize(
    "beams, expect",
    [
        ({"b19": 0.4, "b3": 0.4}, (0.1, -0.6)),  # (b, c, b)
        ({"b22": 0.4, "b1": 0.4}, (0.0, -0.6)),  # (b, b, b)
        ({"b1": 0.4}, (0.05, -0.8)),  # (c, b, b)
        ({"b3": 0.4}, (0.075, -0.4)),  # (c, c, b)
    ],
)
def test_dispatch_wall_follow_when_front_left_blocked(beams, expect):
    cmd, driving = step(scan(**beams), heading=1.0, last=(0.123, 0.456), driving=True)
    assert cmd == pytest.approx(expect)
    assert driving is False


@pytest.mark.parametrize("beams", [{"b0": 0.3}, {"b19": 0.3}, {"b22": 0.3}, {"b0": 0.3, "b20": 0.3}])
def test_repeat_last_when_front_or_front_right_blocked_and_front_left_clear(beams):
    cmd, driving = step(scan(**beams), heading=1.0, last=(0.07, 0.3), driving=True)
    assert cmd == pytest.approx((0.07, 0.3))
    assert driving is False


def test_variant_without_repeat_last_uses_whole_table():
    cmd, _ = step(scan(b0=0.3), heading=1.0, last=(0.07, 0.3), repeat_last=False)
    assert cmd == pytest.approx((0.0, -0.6))  # row (c, b, c)
    cmd, _ = step(scan(b19=0.3), heading=1.0, last=(0.07, 0.3), repeat_last=False)
    assert cmd == pytest.approx((0.1, 0.0))  # row (b, c, c)


def test_go_to_goal_rotate_then_drive_thresholds():
    free = scan()
    assert step(free, heading=0.2) == ((0.0, 0.5), False)  # rotate toward the target (+ = left)
    assert step(free, heading=-0.2) == ((0.0, -0.5), False)
    assert step(free, heading=0.051) == ((0.0, 0.5), False)  # aligning: rotate until |h| <= 0.05
    assert step(free, heading=0.05) == ((0.15, 0.0), True)
    assert step(free, heading=-0.04) == ((0.15, 0.0), True)
    # driving: rotate again as soon as |h| > 0.03
    assert step(free, heading=0.04, driving=True) == ((0.0, 0.5), False)
    assert step(free, heading=-0.031, driving=True) == ((0.0, -0.5), False)
    assert step(free, heading=0.03, driving=True) == ((0.15, 0.0), True)
    # drive speed clipped to the robot limit
    assert step(free, heading=0.0, v_max=0.1) == ((0.1, 0.0), True)


def test_action_scaling_inverts_env_affine_map():
    v_range, w_range = (-0.12, 0.15), (-1.0, 1.0)
    cmd = torch.tensor([[0.15, 0.5], [-0.12, -1.0], [0.0, 0.0], [0.075, -0.4]])
    a = command_to_action(cmd, v_range, w_range)
    assert a[0].tolist() == pytest.approx([1.0, 0.5])
    assert a[1].tolist() == pytest.approx([-1.0, -1.0])
    assert a[2, 0].item() == pytest.approx(2 * 0.12 / 0.27 - 1)
    assert torch.allclose(action_to_command(a, v_range, w_range), cmd, atol=1e-6)
    # another w range (the paper's printed value as an option) changes the action, not the command
    a2 = command_to_action(cmd, v_range, (-2.0, 2.0))
    assert a2[0, 1].item() == pytest.approx(0.25)


def _obs(lidar, heading, dist=1.0):
    return torch.cat([lidar, torch.tensor([[dist, heading]]).expand(lidar.shape[0], 2)], -1)


def test_policy_memory_in_tensordict_and_reset_on_is_init():
    pol = BBAPolicy((-0.12, 0.15), (-1.0, 1.0))
    # step 1: FL blocked -> wall-follow row (c, c, b) = (0.075, -0.4)
    td = TensorDict({"observation": _obs(scan(b3=0.4).expand(2, 24), 1.0)}, [2])
    td = pol(td)
    assert td["bba_last"][0].tolist() == pytest.approx([0.075, -0.4])
    a_wall = td["action"].clone()
    # step 2: only F blocked -> repeat the last command, per robot
    td2 = TensorDict(
        {
            "observation": _obs(scan(b0=0.4).expand(2, 24), 1.0),
            "bba_last": td["bba_last"],
            "bba_driving": td["bba_driving"],
            "is_init": torch.tensor([[False], [True]]),
        },
        [2],
    )
    td2 = pol(td2)
    assert torch.allclose(td2["action"][0], a_wall[0])
    # robot 1 was reset: its memory is zeros -> it repeats (0, 0)
    assert td2["bba_last"][1].tolist() == pytest.approx([0.0, 0.0])
    assert td2["action"].abs().max() <= 1.0


def test_policy_reads_heading_from_observation():
    pol = BBAPolicy()
    td = pol(TensorDict({"observation": _obs(scan(), -math.pi / 2)}, [1]))
    assert td["bba_last"][0].tolist() == pytest.approx([0.0, -0.5])


# ------------------------------------------------------------------------------------------ Bug2: geometry
DEG = math.pi / 180
ANGLES = torch.arange(24, dtype=torch.float64) * 15 * DEG


def t(*rows):
    return torch.tensor(rows, dtype=torch.float32)


def test_mline_signed_distance_sign_and_magnitude():
    start, target = t([0.0, 0.0]).expand(4, 2), t([2.0, 0.0]).expand(4, 2)
    xy = t([1.0, 0.5], [1.0, -0.3], [3.0, 0.0], [-1.0, 0.2])
    d = mline_signed_distance(xy, start, target)
    assert d.tolist() == pytest.approx([0.5, -0.3, 0.0, 0.2])  # + = left of start -> target, the whole line
    # a diagonal line from another start: distance of (0, 1) to the line through (1, 0) and (2, 1) is sqrt(2)
    d = mline_signed_distance(t([0.0, 1.0]), t([1.0, 0.0]), t([2.0, 1.0]))
    assert d.item() == pytest.approx(math.sqrt(2))
    # degenerate m-line (target = start) gives finite values
    assert torch.isfinite(mline_signed_distance(t([1.0, 1.0]), t([0.0, 0.0]), t([0.0, 0.0]))).all()


def test_on_mline_within_tolerance_or_crossed():
    side = t(0.02, -0.02, 0.1, -0.1, 0.1, 0.0)
    prev = t(0.5, 0.5, -0.05, -0.2, 0.2, 0.0)
    assert on_mline(side, prev, 0.03).tolist() == [True, True, True, False, False, True]


@pytest.mark.parametrize(
    "following, side, prev, d_goal, d_hit, expect",
    [
        (True, 0.0, 0.2, 1.0, 1.5, True),  # on the line, closer than the hit point: leave
        (True, 0.05, -0.04, 1.0, 1.5, True),  # crossed the line between two steps (never inside the band)
        (True, 0.0, 0.0, 1.5, 1.5, False),  # at the hit point itself (on the line, not closer)
        (True, 0.0, 0.2, 1.47, 1.5, False),  # closer, but by less than the margin (0.05)
        (True, 0.0, 0.2, 2.0, 1.5, False),  # on the line, farther (behind the hit point / the start side)
        (True, 0.3, 0.2, 0.5, 1.5, False),  # much closer, but off the line
        (False, 0.0, 0.2, 1.0, 1.5, False),  # not following a boundary
    ],
)
def test_leave_condition(following, side, prev, d_goal, d_hit, expect):
    out = leave_condition(torch.tensor([following]), t(side), t(prev), t(d_goal), t(d_hit), tolerance=0.03, margin=0.05)
    assert bool(out[0]) is expect


def test_corridor_clearance_counts_only_the_swept_corridor():
    assert corridor_clearance(scan(b0=0.4), 0.2).item() == pytest.approx(0.4)
    assert corridor_clearance(scan(b2=0.3), 0.2).item() == pytest.approx(0.3 * math.cos(30 * DEG))  # y = 0.15
    # beside the path, ahead-left at y = 0.25 (passes), behind: the corridor reads the lidar's max range
    assert corridor_clearance(scan(b6=0.15, b18=0.15), 0.2).item() == pytest.approx(FAR)
    assert corridor_clearance(scan(b3=0.35), 0.2).item() == pytest.approx(FAR)
    assert corridor_clearance(scan(b12=0.13), 0.2).item() == pytest.approx(FAR)


def wall_scan(distance, normal_deg):
    """Ranges [1, 24] to an infinite straight wall whose nearest point is at ``normal_deg`` and ``distance``."""
    c = torch.cos(ANGLES - normal_deg * DEG)
    r = torch.where(c > 1e-6, distance / c.clamp_min(1e-6), torch.full_like(c, FAR))
    return r.clamp(max=FAR).float().unsqueeze(0)


@pytest.mark.parametrize("normal", [-90.0, -83.0, -97.5, -60.0, -120.0, 5.0, -150.0])
def test_nearest_boundary_bearing_below_beam_spacing(normal):
    r, bearing = nearest_boundary(wall_scan(0.3, normal))
    assert math.degrees(bearing.item()) == pytest.approx(normal, abs=1.5)  # beams are 15 deg apart
    assert 0.3 <= r.item() < 0.3 / math.cos(7.5 * DEG) + 1e-6


def test_nearest_boundary_window_ignores_the_far_side():
    r, bearing = nearest_boundary(scan(b4=0.2, b18=0.4), -165.0, 15.0)  # 60 deg left is outside
    assert r.item() == pytest.approx(0.4) and math.degrees(bearing.item()) == pytest.approx(-90, abs=1e-3)


def test_mirror_scan_swaps_left_and_right():
    m = mirror_scan(scan(b3=0.5, b0=0.75, b12=1.5))
    assert m[0, [21, 0, 12, 3]].tolist() == [0.5, 0.75, 1.5, FAR]


# ------------------------------------------------------------------------- Bug2: boundary following (closed loop)
def raycast(pose, circles=(), walls=()):
    """Ranges [1, 24] from ``pose`` (x, y, yaw) to circles (cx, cy, r) and half-plane walls (nx, ny, c): free
    space is n . p > c, n a unit normal pointing into it."""
    x, y, yaw = pose
    a = ANGLES + yaw
    ux, uy = torch.cos(a), torch.sin(a)
    best = torch.full((24,), FAR, dtype=torch.float64)
    for cx, cy, rad in circles:
        px, py = x - cx, y - cy
        b = px * ux + py * uy
        disc = b * b - (px * px + py * py - rad * rad)
        hit = -b - torch.sqrt(disc.clamp_min(0))
        best = torch.where((disc > 0) & (hit > 0), torch.minimum(best, hit), best)
    for nx, ny, c in walls:
        den = nx * ux + ny * uy
        hit = (c - (nx * x + ny * y)) / torch.where(den < -1e-9, den, -torch.ones_like(den))
        best = torch.where(den < -1e-9, torch.minimum(best, hit), best)
    return best.clamp(0.12, FAR).float().unsqueeze(0)


def drive(pose, steps, side, circles=(), walls=(), v_max=0.15):
    """Unicycle closed loop of the boundary follower alone (dt 0.2 s, docs/design.md §1); returns the poses [steps+1, 3]."""
    p = Bug2Params(follow_side=side)
    out = [pose]
    for _ in range(steps):
        v, w = follow_boundary_command(raycast(pose, circles, walls), p, v_max)[0].tolist()
        x, y, yaw = pose
        mid = yaw + 0.1 * w
        pose = (x + 0.2 * v * math.cos(mid), y + 0.2 * v * math.sin(mid), yaw + 0.2 * w)
        out.append(pose)
    return np.array(out)


@pytest.mark.parametrize("side, yaw", [("right", 0.0), ("left", math.pi)])
def test_follows_a_straight_wall_on_its_side(side, yaw):
    # wall along y = 0, free space y > 0; heading +x the wall is on the right, heading -x on the left
    path = drive((0.0, 0.45, yaw), 250, side, walls=[(0.0, 1.0, 0.0)])
    assert (path[:, 1] > 0.2).all()  # never closer than 0.2 m (collision below 0.12 m)
    assert abs(path[-100:, 1] - Bug2Params().wall_distance).max() < 0.05  # settles at the wall distance
    progress = path[-1, 0] - path[0, 0]
    assert (progress if side == "right" else -progress) > 4.0  # drives along the wall, not away or back


@pytest.mark.parametrize("side, sense", [("right", -1.0), ("left", 1.0)])
def test_circles_a_cylinder_keeping_it_on_its_side(side, sense):
    # cylinder of S2 (r 0.25) at the origin; robot north of it heading +x (right) / -x (left): it is on that side
    yaw = 0.0 if side == "right" else math.pi
    path = drive((0.0, 0.6, yaw), 400, side, circles=[(0.0, 0.0, 0.25)])
    gap = np.hypot(path[:, 0], path[:, 1]) - 0.25
    assert gap.min() > 0.15 and gap[50:].max() < 0.45  # stays close to the boundary, never touches it
    lap = np.unwrap(np.arctan2(path[:, 1], path[:, 0]))
    assert sense * (lap[-1] - lap[0]) > 2 * math.pi  # a full lap, clockwise with the obstacle on the right


def test_turns_at_a_concave_corner_and_keeps_the_side():
    # room corner: wall y = 0 (on the right while heading +x), then wall x = 1.5 ahead
    path = drive((0.0, 0.3, 0.0), 250, "right", walls=[(0.0, 1.0, 0.0), (-1.0, 0.0, -1.5)])
    assert (path[:, 1] > 0.18).all() and (path[:, 0] < 1.5 - 0.18).all()
    assert path[-1, 1] > 2.0 and abs(path[-1, 0] - (1.5 - 0.3)) < 0.08  # now going north along x = 1.5


# ------------------------------------------------------------------------------------------ Bug2: one step
def state(following=False, start=(0.0, 0.0), hit=(0.0, 0.0), side=0.0):
    return Bug2State(torch.tensor([following]), t(list(start)), t(list(hit)), t(side))


def test_hit_point_when_the_corridor_ahead_is_blocked():
    p = Bug2Params()
    pose, target = t([0.5, 0.0, 0.0]), t([2.0, 0.0])
    cmd, new = bug2_step(scan(b0=0.4), pose, target, state(start=(0.0, 0.0)), p, 0.15)
    assert bool(new.following[0]) and new.hit[0].tolist() == pytest.approx([0.5, 0.0])
    assert cmd[0, 1].item() > 0  # right-side following turns left, away from the obstacle
    _, new = bug2_step(scan(b0=0.6), pose, target, state(), p, 0.15)
    assert not bool(new.following[0])  # farther than hit_distance
    _, new = bug2_step(scan(b0=0.4), pose, t([0.8, 0.0]), state(), p, 0.15)
    assert not bool(new.following[0])  # the obstacle is beyond the goal (0.3 m away)
    _, new = bug2_step(scan(b0=0.4), pose, t([0.5, 2.0]), state(), p, 0.15)
    assert not bool(new.following[0])  # not facing the goal: rotating in place hits nothing


def test_leaves_on_the_mline_closer_than_the_hit_point_and_heads_for_the_goal():
    p = Bug2Params()
    target = t([2.0, 0.0])
    follow = state(following=True, start=(0.0, 0.0), hit=(0.5, 0.0), side=0.05)
    cmd, new = bug2_step(scan(b18=0.3), t([1.2, -0.01, 0.0]), target, follow, p, 0.15)
    assert not bool(new.following[0]) and cmd[0].tolist() == pytest.approx([0.15, 0.0], abs=0.02)
    _, new = bug2_step(scan(b18=0.3), t([1.2, 0.5, 0.0]), target, follow, p, 0.15)
    assert bool(new.following[0])  # off the line
    near_hit = state(following=True, start=(0.0, 0.0), hit=(0.5, 0.0), side=0.01)
    _, new = bug2_step(scan(b18=0.3), t([0.52, 0.0, 1.0]), target, near_hit, p, 0.15)
    assert bool(new.following[0])  # back at the hit point: not closer
    assert new.side[0].item() == pytest.approx(0.0, abs=1e-6)  # the signed distance is remembered


# ------------------------------------------------------------------------------------- Bug2: the policy
def _td(n=3, yaw=0.0, **extra):
    obs = torch.cat([torch.full((n, 24), FAR), torch.ones(n, 2)], -1)
    pose = torch.tensor([[0.1 * i, -0.2 * i, yaw] for i in range(n)])
    return TensorDict({"observation": obs, "pose": pose, "target": torch.tensor([[2.0, 1.0]]).expand(n, 2),
                       **extra}, [n])


def test_policy_starts_fresh_when_memory_absent():
    td = Bug2Policy()(_td())
    assert torch.equal(td["bug2_start"], td["pose"][:, :2])  # m-line from the current pose
    assert not td["bug2_mode"].any() and td["bug2_valid"].all()
    assert td["bug2_mode"].shape == (3, 1) and td["bug2_side"].shape == (3, 1)


def test_policy_resets_memory_on_is_init_and_invalid_rows_only():
    mem = {
        "bug2_valid": torch.tensor([[True], [True], [False]]),
        "bug2_mode": torch.ones(3, 1, dtype=torch.bool),
        "bug2_start": torch.full((3, 2), -5.0),
        "bug2_hit": torch.full((3, 2), -4.0),
        "bug2_side": torch.full((3, 1), 0.3),
        "is_init": torch.tensor([[False], [True], [False]]),
    }
    td = Bug2Policy()(_td(**mem))
    assert td["bug2_start"][0].tolist() == [-5.0, -5.0]  # kept
    assert bool(td["bug2_mode"][0])
    for i in (1, 2):  # is_init, and a row zeroed by a partial reset (bug2_valid False)
        assert torch.equal(td["bug2_start"][i], td["pose"][i, :2]) and not bool(td["bug2_mode"][i])


def test_rollout_carries_the_memory_step_to_step():
    from nav.envs import make_env

    env = make_env("s2", num_envs=2, seed=0)
    data = env.rollout(40, make_bba(env), auto_reset=True)
    start = data["bug2_start"]
    assert torch.equal(start, data["pose"][:, :1, :2].expand_as(start))  # the m-line start never moves
    assert data["bug2_valid"].all()


def test_partial_resets_restart_the_mline_from_the_new_start():
    # automatic resets with after_goal="stay": a new goal from where the robot stands, so a new m-line there;
    # the env zeroes the carried entries of the robots it resets (bug2_valid False) and no InitTracker is used
    from nav.envs import make_env

    env = make_env("s2", num_envs=4, seed=1, after_goal="stay")
    data = env.rollout(300, make_bba(env), break_when_any_done=False)
    done = data["next", "done"][..., 0]
    assert done.sum() >= 4
    assert (data["next", "outcome"][done] == 1).all()  # every episode ended at its goal (measured: 11 of 11)
    for i, k in done[:, :-1].nonzero().tolist():
        assert torch.allclose(data["bug2_start"][i, k + 1], data["pose"][i, k + 1, :2])
        if data["bug2_mode"][i, k + 1].item():  # following already: only if it hit right there
            assert torch.allclose(data["bug2_hit"][i, k + 1], data["pose"][i, k + 1, :2])


def test_actions_stay_in_the_box_and_respect_the_velocity_limits():
    g = torch.Generator().manual_seed(0)
    n = 2000
    obs = torch.cat([0.12 + 3.4 * torch.rand(n, 24, generator=g) ** 3, torch.rand(n, 2, generator=g)], -1)
    pose = torch.cat([4 * torch.rand(n, 2, generator=g) - 2, 7 * torch.rand(n, 1, generator=g) - 3.5], -1)
    target = 4 * torch.rand(n, 2, generator=g) - 2
    mode = torch.rand(n, 1, generator=g) > 0.5
    for v_range, w_range in [((-0.12, 0.15), (-1.0, 1.0)), ((-0.1, 0.1), (-0.5, 0.5)), ((-0.12, 0.15), (-2.0, 2.0))]:
        td = TensorDict({"observation": obs, "pose": pose, "target": target, "bug2_valid": torch.ones(n, 1, dtype=torch.bool),
                         "bug2_mode": mode, "bug2_start": torch.zeros(n, 2), "bug2_hit": pose[:, :2],
                         "bug2_side": torch.zeros(n, 1)}, [n])
        a = Bug2Policy(v_range, w_range)(td)["action"]
        assert a.abs().max() <= 1.0
        cmd = action_to_command(a, v_range, w_range)
        assert cmd[:, 0].min() >= -1e-6 and cmd[:, 0].max() <= min(v_range[1], 0.15) + 1e-6  # never reverses
        assert cmd[:, 1].abs().max() <= min(w_range[1], 1.0) + 1e-6  # w_max 1 rad/s, and the env's bound
        assert cmd[:, 0].max() > 0.09 and cmd[:, 1].abs().max() > 0.49  # not trivially still


def test_make_bba_variants_and_options():
    from nav.envs import make_env

    assert isinstance(make_bba(), Bug2Policy)  # the default baseline
    env = make_env("s1", num_envs=1, w_range=(-2.0, 2.0))
    pol = make_bba(env, wall_distance=0.25, threshold=0.4, repeat_last=False)  # the table's keys are ignored
    assert isinstance(pol, Bug2Policy) and pol.params.wall_distance == 0.25 and pol.w_range == (-2.0, 2.0)
    tab = make_bba(env, variant="table", threshold=0.4, repeat_last=False, wall_distance=0.25)
    assert isinstance(tab, BBAPolicy) and tab.threshold == 0.4 and not tab.repeat_last and tab.w_range == (-2.0, 2.0)
    with pytest.raises(TypeError):
        make_bba(env, wall_distanse=0.3)
    with pytest.raises(ValueError):
        make_bba(env, variant="bug1")
    with pytest.raises(ValueError):
        make_bba(env, follow_side="up")


def test_config_bba_section_is_bug2_with_the_documented_defaults():
    cfg = yaml.safe_load((pathlib.Path(__file__).resolve().parent.parent / "configs" / "evaluate.yaml").read_text())
    bba = cfg["bba"]
    assert bba["variant"] == "bug2"
    defaults = Bug2Params()
    for key in Bug2Params.__dataclass_fields__:
        assert key in bba, key
        assert bba[key] == getattr(defaults, key), key
    assert isinstance(make_bba(**bba), Bug2Policy)


# ------------------------------------------------------------------------------------------ closed loop
envs = pytest.importorskip("nav.envs")


def _evaluate(scenario, variant="bug2", trials_per_target=1, **knobs):
    from nav.evaluation.protocol import BBASpec, evaluate_policy

    return evaluate_policy(BBASpec(variant=variant), scenario, trials_per_target=trials_per_target, seed=0, **knobs)


@pytest.mark.parametrize("variant", ["bug2", "table"])
def test_bba_reaches_every_s1_target(variant):
    trials, summary = _evaluate("s1", variant)
    assert summary["success"] == 100.0, trials[["target_index", "outcome", "steps"]]
    assert (trials["outcome"] == "goal").all()
    # each goal is reached near its target (goal radius 0.25 m)
    assert (trials["final_distance"] < 0.26).all()


def test_bug2_never_collides_in_s1_with_lidar_noise():
    trials, summary = _evaluate("s1", trials_per_target=3, range_noise_std=0.01)
    assert summary["success"] == 100.0 and summary["collision"] == 0.0, trials[["target_index", "outcome"]]


def test_bug2_gets_around_the_s2_cylinder_on_the_straight_line():
    # the start-goal line to (-1.5, -1.5) runs through the centre of the cylinder at (-0.6, -0.6), r 0.25
    trials, _ = _evaluate("s2", trials_per_target=2, range_noise_std=0.01)
    poses = trials.attrs["poses"]
    for i in np.flatnonzero(trials["target_index"].to_numpy() == 0):
        assert trials["outcome"].iloc[i] == "goal"
        xy = poses[i, : trials["steps"].iloc[i] + 1, :2]
        assert (np.hypot(xy[:, 0] + 0.6, xy[:, 1] + 0.6) - 0.25).min() > 0.12  # around it, not through it
        off_line = np.abs(xy[:, 0] - xy[:, 1]) / math.sqrt(2)
        assert off_line.max() > 0.25 + 0.105  # left the line by more than the cylinder's radius + the body


@pytest.mark.parametrize("scenario", ["s2", "s3", "s4", "extra"])
def test_bug2_on_other_scenarios(scenario):
    # noise-free, one trial per target: every target of S2-S4 is reachable by boundary following, measured
    # 4/4 on each (and 100 % of the 100 noisy trials of S2-S4, 96 % on extra: see nav/bba.py)
    trials, summary = _evaluate(scenario)
    assert len(trials) == 4
    assert summary["collision"] == 0.0, trials[["target_index", "outcome", "steps"]]
    assert (trials["outcome"] == "goal").sum() >= (3 if scenario == "extra" else 4), trials[["target_index", "outcome"]]
    assert np.isfinite(trials["path_length"]).all() and (trials["path_length"] > 0).all()
    assert summary["success"] + summary["collision"] + summary["timeout"] == pytest.approx(100.0)


@pytest.mark.parametrize("variant", ["bug2", "table"])
def test_under_the_clip_action_map_the_action_is_the_command_and_reaches_goals(variant):
    """action_map clip (setup=authors): the env reads the action as (v m/s, w rad/s), so the BBA passes its command
    through instead of inverting the affine map; on S1 it still drives to its goals."""
    from nav.envs import make_env

    env = make_env("s1", num_envs=2, seed=0, action_map="clip", v_range=(-0.1, 0.12), w_range=(-1.5, 1.5),
                   goal_radius=0.35)
    pol = make_bba(env, variant=variant)
    assert pol.action_map == "clip" and make_bba(make_env("s1", num_envs=1), variant=variant).action_map == "affine"
    data = env.rollout(400, pol, break_when_any_done=False)
    a = data["action"]
    assert a[..., 0].max() <= 0.12 + 1e-6 and a[..., 0].max() > 0.09  # m/s: the command, not [-1, 1]
    done = data["next", "done"].squeeze(-1)
    assert (data["next", "outcome"][done] == 1).sum() >= 2
