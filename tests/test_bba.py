"""BBA (SPEC §5): sector logic on hand-made lidar arrays, the wall-follow table row by row, go-to-goal
thresholds, repeat-last memory, action scaling, and the closed loop on the scenarios."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from nav.bba import (
    BBAPolicy,
    action_to_command,
    bba_command,
    command_to_action,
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


# ------------------------------------------------------------------------------------------ closed loop
envs = pytest.importorskip("nav.envs")


def test_bba_reaches_every_s1_target():
    from nav.evaluate import evaluate_policy

    trials, summary = evaluate_policy("bba", "s1", trials_per_target=1, seed=0)
    assert summary["success"] == 100.0, trials[["target_index", "outcome", "steps"]]
    assert (trials["outcome"] == "goal").all()
    # each goal is reached near its target (goal radius 0.25 m)
    assert (trials["final_distance"] < 0.26).all()


@pytest.mark.parametrize("scenario", ["s2", "s3", "s4", "extra"])
def test_bba_runs_on_other_scenarios(scenario):
    from nav.evaluate import evaluate_policy

    trials, summary = evaluate_policy("bba", scenario, trials_per_target=1, seed=0)
    assert len(trials) == 4
    assert set(trials["outcome_code"]) <= {1, 2, 3}
    assert np.isfinite(trials["path_length"]).all() and (trials["path_length"] > 0).all()
    assert summary["success"] + summary["collision"] + summary["timeout"] == pytest.approx(100.0)
