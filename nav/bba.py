"""The behaviour-based baseline (BBA) of the paper, as batched TorchRL policies (docs/design.md §5): two variants.

**Bug2 (default, ``variant="bug2"``, :class:`Bug2Policy`).** The authors' controller is
``algorithms/bug2.py``, class ``BUG2``, of their repo victorkich/Parallel-Turtle-DRL (their figures are
``BUG2_S*_SIM.png``), i.e. Bug2 of Lumelsky & Stepanov (1987, "Path-planning strategies for a point mobile
automaton moving amidst unknown obstacles of arbitrary shape"). Its versions there disagree with each other
(thresholds 0.4 / 0.54; the version read for this module keeps no m-line and has a mirrored sector layout
commented out), so the classical algorithm is implemented here, with a lidar boundary follower:

1. *motion to goal* along the m-line (the line from the robot's position at the episode start to the target);
2. at a *hit point* (an obstacle closer than ``hit_distance`` in the corridor ahead), *boundary following*:
   keep the obstacle on one fixed side (``follow_side``) at about ``wall_distance``;
3. *leave* when back on the m-line at a point closer to the goal than the hit point, and go to 1.

Positions come from the env's "pose" and "target" keys (every tensordict of ``nav.envs.NavEnv`` carries
them). Parameters: :class:`Bug2Params`, the same for every scenario.

Measured (docs/design.md §6 protocol, 100 trials, lidar noise 0.01 m, seed 0; success / collision / timeout %):
S1 100/0/0, S2 100/0/0, S3 100/0/0, S4 100/0/0, extra 96/0/4 (paper's BBA: S1 100, S2 62, S3 75, S4 73).
On extra the start-goal line to (0.5, -3.5) passes ~2 cm outside the hit corridor at the spur's corner, so
the lidar noise decides whether it is a hit; after a hit, the fixed right-hand direction goes round the
L + spur (one boundary: their 0.4 m gap is closed at this ``wall_distance``), longer than 500 steps.
With ``follow_side="left"`` (same other parameters): S1-S4 100 %, extra 50 %.

**Rule table (``variant="table"``, :class:`BBAPolicy`).** A reactive rule table read from one version of
the authors' code (docs/design.md §5), reproduced as it is, flaws included: followed literally it drives into the S2
cylinders. Sectors over the 24 beams (beam ``i`` at ``15 * i`` degrees, 0 = straight ahead, + = left,
indices mod 24): front-right FR = {-2, -3, -4, -5}, front F = {-2, -1, 0, 1}, front-left FL = {1, 2, 3, 4}.
A sector is *blocked* when its minimum range is below ``threshold`` (0.54 m). Per robot and step:

1. no sector blocked -> **go to goal**: rotate in place at ``±rotate_w`` (0.5 rad/s, sign of the heading
   error) until ``|heading| <= 0.05``, then drive straight at ``drive_v`` (0.15 m/s, clipped to the robot's
   ``v_range``); while driving, rotate again as soon as ``|heading| > 0.03``. The rotate/drive mode is the
   per-robot flag ``"bba_driving"`` (the hysteresis needs it).
2. FL blocked -> **wall-follow** by the (FR, F, FL) table :data:`WALL_FOLLOW` (keeps the obstacle on the
   robot's left).
3. F or FR blocked while FL is clear -> **repeat the last command** (per-robot memory ``"bba_last"``).

Only the four table rows with FL blocked are reachable through this dispatch (rows with FL clear are
superseded by rules 1 and 3); the table is kept whole as the authors wrote it and each row is unit tested
through :func:`wall_follow_command`. ``repeat_last=False`` is a documented variant (not the authors' rule):
every blocked case uses the whole table. Noise-free, one trial per target, the docs/design.md §5 rule scores S1 100 / S2 0 /
S3 50 / S4 50 %; with lidar noise 0.01 m over 100 trials S1 97, S2 1 (98 % collisions), S3 20, S4 50, extra 1.

Per-robot memory lives in the tensordict, not in the module, so one module serves any batch and
``env.rollout`` carries it from step to step (``step_mdp`` keeps extra root keys). Table variant:

* ``"bba_last"`` [N, 2] float: the previous (v, w) command in m/s, rad/s (zeros when absent);
* ``"bba_driving"`` [N, 1] bool: go-to-goal mode (False = rotating; False when absent).

Both are reset (zeros / False) for robots whose ``"is_init"`` is True (torchrl's ``InitTracker``), so an
auto-resetting loop (collector) starts every episode fresh; at a fresh ``env.reset`` the keys are absent and
default to the reset values. Bug2's memory (``"bug2_*"``) is described in :class:`Bug2Policy`.

The command (v, w) is mapped back to the env's action in [-1, 1]^2 by inverting the env's affine scaling
(``a = 2 (v - v_lo) / (v_hi - v_lo) - 1``), with the ranges read from the env (:func:`make_bba`), so the
BBA runs through the same evaluation code as the learned agents. Under the env's ``action_map="clip"`` the
action is the command itself (m/s, rad/s), so it is passed through.
"""


from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

NUM_BEAMS = 24
# Beam indices of each sector (docs/design.md §5), negative = to the right, taken mod 24.
FRONT_RIGHT = tuple(i % NUM_BEAMS for i in (-2, -3, -4, -5))
FRONT = tuple(i % NUM_BEAMS for i in (-2, -1, 0, 1))
FRONT_LEFT = (1, 2, 3, 4)

# Wall-follow table of docs/design.md §5: (FR blocked, F blocked, FL blocked) -> (v m/s, w rad/s).
WALL_FOLLOW: dict[tuple[bool, bool, bool], tuple[float, float]] = {
    (True, False, True): (0.1, -0.6),
    (True, True, True): (0.0, -0.6),
    (False, True, True): (0.05, -0.8),
    (True, True, False): (0.05, -0.8),
    (False, False, False): (0.1, 0.6),
    (False, False, True): (0.075, -0.4),
    (False, True, False): (0.0, -0.6),
    (True, False, False): (0.1, 0.0),
}


def _table_tensor(dtype=torch.float32, device=None) -> torch.Tensor:
    """WALL_FOLLOW as an [8, 2] tensor indexed by code = 4 FR + 2 F + FL."""
    out = torch.zeros(8, 2, dtype=dtype, device=device)
    for (fr, f, fl), cmd in WALL_FOLLOW.items():
        out[4 * int(fr) + 2 * int(f) + int(fl)] = torch.tensor(cmd, dtype=dtype)
    return out


def sectors_blocked(lidar: torch.Tensor, threshold: float = 0.54) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(FR, F, FL) blocked flags, each [N] bool, from ranges [N, 24] (docs/design.md §5)."""
    if lidar.shape[-1] != NUM_BEAMS:
        raise ValueError(f"BBA expects {NUM_BEAMS} lidar beams, got shape {tuple(lidar.shape)}")
    fr = lidar[..., list(FRONT_RIGHT)].amin(-1) < threshold
    f = lidar[..., list(FRONT)].amin(-1) < threshold
    fl = lidar[..., list(FRONT_LEFT)].amin(-1) < threshold
    return fr, f, fl


def wall_follow_command(fr: torch.Tensor, f: torch.Tensor, fl: torch.Tensor) -> torch.Tensor:
    """Row of the wall-follow table for each robot: [N, 2] (v, w)."""
    code = 4 * fr.long() + 2 * f.long() + fl.long()
    return _table_tensor(device=code.device)[code]


def bba_command(
    lidar: torch.Tensor,
    heading: torch.Tensor,
    last_cmd: torch.Tensor,
    driving: torch.Tensor,
    *,
    threshold: float = 0.54,
    rotate_w: float = 0.5,
    drive_v: float = 0.15,
    v_max: float = float("inf"),
    align_tol: float = 0.05,
    realign_tol: float = 0.03,
    repeat_last: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One BBA step for a batch of robots (pure function, docs/design.md §5).

    Args:
        lidar: [N, 24] ranges (m). heading: [N] heading error (rad, + = target to the left).
        last_cmd: [N, 2] previous (v, w). driving: [N] bool go-to-goal mode (True = driving).
        repeat_last: True (docs/design.md §5): F or FR blocked with FL clear repeats ``last_cmd``. False (a variant, not
            the authors' rule): every blocked case uses the full wall-follow table.
    Returns:
        (cmd [N, 2] (v m/s, w rad/s), driving [N] bool) -- the new command and mode.
    """
    lidar = lidar.float()
    heading = heading.reshape(lidar.shape[:-1]).to(lidar.dtype)
    last_cmd = last_cmd.to(lidar.dtype)
    driving = driving.reshape(lidar.shape[:-1]).bool()
    fr, f, fl = sectors_blocked(lidar, threshold)

    # 1. go to goal (hysteresis: stop rotating at 0.05, start again above 0.03).
    tol = torch.where(driving, torch.full_like(heading, realign_tol), torch.full_like(heading, align_tol))
    rotate = heading.abs() > tol
    v_drive = min(drive_v, v_max)
    goal_v = torch.where(rotate, torch.zeros_like(heading), torch.full_like(heading, v_drive))
    goal_w = torch.where(rotate, rotate_w * torch.sign(heading), torch.zeros_like(heading))
    goal_cmd = torch.stack([goal_v, goal_w], -1)

    free = ~(fr | f | fl)
    wall = wall_follow_command(fr, f, fl).to(lidar.dtype)
    blocked_cmd = torch.where(fl.unsqueeze(-1), wall, last_cmd) if repeat_last else wall  # 2. / 3.
    cmd = torch.where(free.unsqueeze(-1), goal_cmd, blocked_cmd)
    # Leaving go-to-goal resets its mode: it starts by aligning again.
    new_driving = free & ~rotate
    return cmd, new_driving


def command_to_action(cmd: torch.Tensor, v_range, w_range) -> torch.Tensor:
    """Invert the env's affine action scaling: (v, w) -> a in [-1, 1]^2 (docs/design.md §1)."""
    lo = torch.tensor([v_range[0], w_range[0]], dtype=cmd.dtype, device=cmd.device)
    hi = torch.tensor([v_range[1], w_range[1]], dtype=cmd.dtype, device=cmd.device)
    return (2.0 * (cmd - lo) / (hi - lo) - 1.0).clamp(-1.0, 1.0)


def to_action(cmd: torch.Tensor, v_range, w_range, action_map: str = "affine") -> torch.Tensor:
    """The env's action for command (v, w): the inverse affine map, or the command itself under ``clip``."""
    return cmd if action_map == "clip" else command_to_action(cmd, v_range, w_range)


def action_to_command(action: torch.Tensor, v_range, w_range) -> torch.Tensor:
    """The env's scaling a in [-1, 1]^2 -> (v, w) (for checks and export contracts)."""
    lo = torch.tensor([v_range[0], w_range[0]], dtype=action.dtype, device=action.device)
    hi = torch.tensor([v_range[1], w_range[1]], dtype=action.dtype, device=action.device)
    return lo + (action.clamp(-1, 1) + 1.0) * 0.5 * (hi - lo)


class BBAPolicy(TensorDictModuleBase):
    """BBA as a TensorDict policy: reads "observation" [N, 26] (24 ranges, distance, heading error),
    "bba_last", "bba_driving", "is_init" (optional); writes "action", "bba_last", "bba_driving".

    Works with ``env.rollout(policy=...)`` and with torchrl collectors (add ``InitTracker`` so the memory
    resets per robot at each episode start).
    """

    def __init__(
        self,
        v_range=(-0.12, 0.15),
        w_range=(-1.0, 1.0),
        *,
        observation_key="observation",
        action_key="action",
        threshold: float = 0.54,
        repeat_last: bool = True,
        action_map: str = "affine",
    ):
        super().__init__()
        self.repeat_last = bool(repeat_last)
        self.action_map = action_map
        self.v_range = tuple(float(x) for x in v_range)
        self.w_range = tuple(float(x) for x in w_range)
        self.threshold = threshold
        self.observation_key = observation_key
        self.action_key = action_key
        self.in_keys = [observation_key]
        self.out_keys = [action_key, "bba_last", "bba_driving"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get(self.observation_key)
        batch = obs.shape[:-1]
        lidar, heading = obs[..., :NUM_BEAMS], obs[..., NUM_BEAMS + 1]
        last = td.get("bba_last", None)
        driving = td.get("bba_driving", None)
        last = torch.zeros(*batch, 2, dtype=obs.dtype, device=obs.device) if last is None else last.to(obs.dtype)
        driving = torch.zeros(*batch, 1, dtype=torch.bool, device=obs.device) if driving is None else driving
        is_init = td.get("is_init", None)
        if is_init is not None:
            is_init = is_init.reshape(*batch, 1).bool()
            last = torch.where(is_init, torch.zeros_like(last), last)
            driving = driving & ~is_init
        flat = lidar.reshape(-1, NUM_BEAMS)
        cmd, new_driving = bba_command(
            flat,
            heading.reshape(-1),
            last.reshape(-1, 2),
            driving.reshape(-1),
            threshold=self.threshold,
            v_max=self.v_range[1],
            repeat_last=self.repeat_last,
        )
        cmd = cmd.reshape(*batch, 2).to(obs.dtype)
        td.set(self.action_key, to_action(cmd, self.v_range, self.w_range, self.action_map))
        td.set("bba_last", cmd)
        td.set("bba_driving", new_driving.reshape(*batch, 1))
        return td


# ============================================================================ Bug2 (the default baseline)
BEAM_STEP = 2.0 * math.pi / NUM_BEAMS  # beam i at 15 i degrees, counter-clockwise (docs/design.md §1)
FOLLOW_SIDES = ("right", "left")
#: per-robot memory of the Bug2 policy in the tensordict (see Bug2Policy)
BUG2_KEYS = ("bug2_valid", "bug2_mode", "bug2_start", "bug2_hit", "bug2_side")


@dataclass(frozen=True)
class Bug2Params:
    """Bug2's parameters (configs/evaluate.yaml ``bba:``), one set for every scenario.

    Distances are lidar ranges, i.e. from the robot's centre (body radius 0.105 m, collision below 0.12 m).
    The boundary follower tracks the offset curve at ``wall_distance`` around the obstacles, so a gap narrower
    than about twice that joins two obstacles into one boundary: 0.3 m keeps S2's 0.7 m gaps between the
    cylinders open (at 0.35 m the four cylinders close into a ring around the start and Bug2 circles inside it).
    A narrow ``window_ahead`` keeps an obstacle ahead on the far side from taking over as the followed one
    (that too closes gaps); the corridor test still turns the robot away from anything right in front.
    """

    hit_distance: float = 0.45  # an obstacle closer than this (m) in the corridor ahead is a hit point
    corridor_half_width: float = 0.2  # half-width (m) of that corridor: robot radius 0.105 + margin
    wall_distance: float = 0.3  # boundary following keeps the obstacle at this range (m); gaps < 2x it are closed
    follow_side: str = "right"  # side the obstacle is kept on (classical Bug2: one fixed local direction)
    leave_margin: float = 0.05  # leave only at m-line points closer to the goal than the hit point by this (m)
    line_tolerance: float = 0.03  # |distance to the m-line| (m) counted as on it (crossings count as well)
    turn_tolerance: float = 0.35  # go to goal: rotate in place while |heading error| exceeds this (rad)
    heading_gain: float = 1.5  # go to goal: w = gain * heading error (1/s)
    follow_speed: float = 0.15  # boundary following: forward speed (m/s) with a clear corridor ahead
    bearing_gain: float = 1.0  # boundary following: w (rad/s) per rad of error of the obstacle's bearing
    distance_gain: float = 3.0  # boundary following: w (rad/s) per m of error of the obstacle's range
    max_distance_error: float = 0.2  # boundary following: the range error is clipped to +- this (m)
    window_behind: float = 165.0  # followed point: nearest return with bearing in [-window_behind, window_ahead]
    window_ahead: float = 15.0  # (deg, right-side following; mirrored for left); others count only via the corridor
    slow_distance: float = 0.4  # boundary following: slow down and turn away below this clearance ahead (m)
    stop_distance: float = 0.2  # boundary following: turn in place at this clearance ahead (m)
    w_max: float = 1.0  # bound on |w| (rad/s) of Bug2's commands (also clipped to the env's w_range)

    def __post_init__(self):
        if self.follow_side not in FOLLOW_SIDES:
            raise ValueError(f"follow_side must be one of {FOLLOW_SIDES}, got {self.follow_side!r}")
        if not 0 < self.stop_distance < self.slow_distance:
            raise ValueError(f"need 0 < stop_distance < slow_distance, got {self.stop_distance}, {self.slow_distance}")


def beam_angles(dtype=torch.float32, device=None) -> torch.Tensor:
    """Beam bearings [24] in (-pi, pi] (0 = ahead, + = left), docs/design.md §1."""
    a = torch.arange(NUM_BEAMS, dtype=torch.float64) * BEAM_STEP
    return torch.atan2(torch.sin(a), torch.cos(a)).to(dtype=dtype, device=device)


def wrap(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi, pi]."""
    return torch.atan2(torch.sin(a), torch.cos(a))


def mline_signed_distance(xy: torch.Tensor, start: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Signed distance [N] (m) of points ``xy`` [N, 2] to the m-line through ``start`` and ``target`` [N, 2]
    (+ = left of the direction start -> target). Bug2 (Lumelsky & Stepanov 1987) leaves an obstacle only on
    this line, which is what makes it complete, unlike the purely reactive rule table."""
    d = target - start
    p = xy - start
    norm = torch.linalg.vector_norm(d, dim=-1).clamp_min(1e-9)
    return (d[..., 0] * p[..., 1] - d[..., 1] * p[..., 0]) / norm


def on_mline(side: torch.Tensor, prev_side: torch.Tensor, tolerance: float) -> torch.Tensor:
    """[N] bool: on the m-line now (``|side| <= tolerance``) or crossed it since the last step (sign change).

    The crossing test matters: a robot moving 3 cm per step can step over a thin tolerance band."""
    return (side.abs() <= tolerance) | (side * prev_side < 0)


def leave_condition(following, side, prev_side, d_goal, d_hit, *, tolerance: float, margin: float) -> torch.Tensor:
    """Bug2's leave rule [N] bool: following a boundary AND on the m-line AND closer to the goal than the hit
    point (by ``margin``: strictly closer, so the hit point itself, which is on the line, never qualifies and
    each leave point is closer than the last -- the progress argument of Bug2's completeness proof)."""
    return following & on_mline(side, prev_side, tolerance) & (d_goal < d_hit - margin)


def corridor_clearance(lidar: torch.Tensor, half_width: float) -> torch.Tensor:
    """Distance ahead [N] (m) to the nearest lidar return inside the straight corridor the robot sweeps
    (``x > 0``, ``|y| < half_width`` in the robot frame): the lidar's max range when it is clear.

    A "front sector below a threshold" test measured along the direction of travel: it does not flag an obstacle
    beside the path (e.g. the one just left, at the wall distance) as a hit, which a plain sector minimum does."""
    ang = beam_angles(lidar.dtype, lidar.device)
    x, y = lidar * torch.cos(ang), lidar * torch.sin(ang)
    inside = (x > 0) & (y.abs() < half_width)
    return torch.where(inside, x, torch.full_like(x, math.inf)).amin(-1)


def nearest_boundary(lidar: torch.Tensor, lo: float = -165.0, hi: float = 45.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Range [N] and bearing [N] (rad) of the nearest return among the beams with bearing in [lo, hi] degrees.

    The bearing is refined below the 15-degree beam spacing by a parabola through the inverse ranges of the
    nearest beam and its two neighbours (for a flat wall ``1/r = cos(a - a0) / d`` peaks at its normal ``a0``),
    so the boundary follower has no 15-degree dead band."""
    ang = beam_angles(lidar.dtype, lidar.device)
    deg = torch.rad2deg(ang)
    window = (deg >= lo - 1e-3) & (deg <= hi + 1e-3)
    masked = torch.where(window, lidar, torch.full_like(lidar, math.inf))
    r, k = masked.min(-1)
    inv = 1.0 / lidar.clamp_min(1e-6)
    y0 = inv.gather(-1, k.unsqueeze(-1)).squeeze(-1)
    ym = inv.gather(-1, ((k - 1) % NUM_BEAMS).unsqueeze(-1)).squeeze(-1)
    yp = inv.gather(-1, ((k + 1) % NUM_BEAMS).unsqueeze(-1)).squeeze(-1)
    curv = ym - 2.0 * y0 + yp
    ok = curv < -1e-9
    delta = torch.where(ok, (ym - yp) / (2.0 * torch.where(ok, curv, -torch.ones_like(curv))), torch.zeros_like(curv))
    return r, wrap(ang[k] + delta.clamp(-0.5, 0.5) * BEAM_STEP)


def mirror_scan(lidar: torch.Tensor) -> torch.Tensor:
    """The scan seen in a mirror through the robot's heading: beam i <- beam -i (left and right swapped)."""
    return lidar[..., [(-i) % NUM_BEAMS for i in range(NUM_BEAMS)]]


def follow_right_command(lidar: torch.Tensor, p: Bug2Params, v_max: float) -> torch.Tensor:
    """Boundary following with the obstacle on the robot's right: [N, 2] (v, w).

    A proportional controller on the nearest boundary point (bearing -90 deg, range ``wall_distance``):
    ``w = k_b (bearing + pi/2) + k_d (wall_distance - range)`` (turn left when the obstacle drifts ahead or
    comes too close, right when it falls behind or away: this wraps convex corners). Ahead, the corridor
    clearance scales the speed down from ``slow_distance`` to ``stop_distance`` and blends in a left turn
    (concave corners, walls ahead), so the robot turns in place rather than drive into a wall."""
    r, bearing = nearest_boundary(lidar, -p.window_behind, p.window_ahead)
    e_d = (p.wall_distance - r).clamp(-p.max_distance_error, p.max_distance_error)
    w = p.bearing_gain * wrap(bearing + math.pi / 2) + p.distance_gain * e_d
    front = corridor_clearance(lidar, p.corridor_half_width)
    s = ((front - p.stop_distance) / (p.slow_distance - p.stop_distance)).clamp(0.0, 1.0)
    w = (s * w.clamp(-p.w_max, p.w_max) + (1.0 - s) * p.w_max).clamp(-p.w_max, p.w_max)
    v = min(p.follow_speed, v_max) * s
    return torch.stack([v, w], -1)


def follow_boundary_command(lidar: torch.Tensor, p: Bug2Params, v_max: float) -> torch.Tensor:
    """Boundary following on ``p.follow_side``: the left side is the right-side controller on the mirrored
    scan with the turn mirrored back, so both sides share one (tested) controller."""
    if p.follow_side == "right":
        return follow_right_command(lidar, p, v_max)
    cmd = follow_right_command(mirror_scan(lidar), p, v_max)
    return torch.stack([cmd[..., 0], -cmd[..., 1]], -1)


def go_to_goal_command(heading: torch.Tensor, p: Bug2Params, v_max: float) -> torch.Tensor:
    """Motion to goal [N, 2]: rotate in place while ``|heading| > turn_tolerance``, else drive at ``v_max``
    with ``w = heading_gain * heading`` (from a point of the m-line this moves along it)."""
    w = (p.heading_gain * heading).clamp(-p.w_max, p.w_max)
    v = torch.where(heading.abs() > p.turn_tolerance, torch.zeros_like(heading), torch.full_like(heading, v_max))
    return torch.stack([v, w], -1)


@dataclass
class Bug2State:
    """Per-robot Bug2 memory: ``following`` [N] bool (boundary-following mode), ``start`` [N, 2] (m-line start:
    the pose at the episode start), ``hit`` [N, 2] (last hit point), ``side`` [N] (signed m-line distance at the
    previous step, for the crossing test)."""

    following: torch.Tensor
    start: torch.Tensor
    hit: torch.Tensor
    side: torch.Tensor

    @classmethod
    def fresh(cls, xy: torch.Tensor) -> Bug2State:
        """The state at an episode start: motion to goal, m-line from ``xy``."""
        n = xy.shape[0]
        return cls(torch.zeros(n, dtype=torch.bool, device=xy.device), xy.clone(), xy.clone(),
                   torch.zeros(n, dtype=xy.dtype, device=xy.device))

    def where(self, mask: torch.Tensor, other: Bug2State) -> Bug2State:
        """Rows of ``other`` where ``mask`` [N] is True, else own rows."""
        m2 = mask.unsqueeze(-1)
        return Bug2State(torch.where(mask, other.following, self.following), torch.where(m2, other.start, self.start),
                         torch.where(m2, other.hit, self.hit), torch.where(mask, other.side, self.side))


def bug2_step(lidar, pose, target, state: Bug2State, p: Bug2Params, v_max: float) -> tuple[torch.Tensor, Bug2State]:
    """One Bug2 step (Lumelsky & Stepanov 1987) for a batch: (cmd [N, 2] (v, w), new state). Pure function.

    1. Following a boundary, leave (:func:`leave_condition`) on the m-line closer to the goal than the hit point.
    2. Moving to the goal and facing it (``|heading| <= turn_tolerance``), an obstacle in the corridor ahead
       closer than ``hit_distance`` and than the goal is a hit: remember the point, follow the boundary.
    3. Command: boundary following or motion to goal, by mode.
    """
    xy, yaw = pose[..., :2], pose[..., 2]
    to_goal = target - xy
    d_goal = torch.linalg.vector_norm(to_goal, dim=-1)
    heading = wrap(torch.atan2(to_goal[..., 1], to_goal[..., 0]) - yaw)
    side = mline_signed_distance(xy, state.start, target)
    d_hit = torch.linalg.vector_norm(target - state.hit, dim=-1)
    leave = leave_condition(state.following, side, state.side, d_goal, d_hit,
                            tolerance=p.line_tolerance, margin=p.leave_margin)
    following = state.following & ~leave
    front = corridor_clearance(lidar, p.corridor_half_width)
    hit = ~following & (heading.abs() <= p.turn_tolerance) & (front < p.hit_distance) & (front < d_goal)
    following = following | hit
    hit_xy = torch.where(hit.unsqueeze(-1), xy, state.hit)
    cmd = torch.where(following.unsqueeze(-1), follow_boundary_command(lidar, p, v_max),
                      go_to_goal_command(heading, p, v_max))
    return cmd, Bug2State(following, state.start, hit_xy, side)


class Bug2Policy(TensorDictModuleBase):
    """Classical Bug2 as a TensorDict policy (the default BBA, docs/design.md §5).

    Reads "observation" [N, 26] (its first 24 entries: the lidar ranges), "pose" [N, 3] (x, y, yaw; world
    frame, every env tensordict carries it), "target" [N, 2] and the memory below; writes "action" (the
    (v, w) command mapped to [-1, 1]^2 by :func:`command_to_action`, whose clamp is exactly clipping (v, w) to
    the env's box) and the memory. Commands are v in [0, min(follow_speed, v_hi)], |w| <= w_max.

    Per-robot memory in the tensordict (so one module serves any batch and ``env.rollout`` carries it):
    "bug2_valid" [N, 1] bool, "bug2_mode" [N, 1] bool (True = following a boundary), "bug2_start" [N, 2]
    (m-line start), "bug2_hit" [N, 2] (hit point), "bug2_side" [N, 1] (previous signed m-line distance).
    A robot starts fresh (m-line from its current pose) where the memory is absent, where "is_init" is True
    (torchrl's ``InitTracker``), or where "bug2_valid" is False -- which also covers the env's partial resets,
    which zero the carried entries of the robots they reset.
    """

    def __init__(self, v_range=(-0.12, 0.15), w_range=(-1.0, 1.0), *, observation_key="observation",
                 action_key="action", action_map: str = "affine", **params):
        super().__init__()
        self.params = Bug2Params(**params)
        self.action_map = action_map
        self.v_range = tuple(float(x) for x in v_range)
        self.w_range = tuple(float(x) for x in w_range)
        self.observation_key = observation_key
        self.action_key = action_key
        self.in_keys = [observation_key, "pose", "target"]
        self.out_keys = [action_key, *BUG2_KEYS]

    def _state(self, td: TensorDictBase, xy: torch.Tensor) -> Bug2State:
        n = xy.shape[0]
        valid = td.get("bug2_valid", None)
        valid = torch.zeros(n, dtype=torch.bool, device=xy.device) if valid is None else valid.reshape(n).bool()
        is_init = td.get("is_init", None)
        if is_init is not None:
            valid = valid & ~is_init.reshape(n).bool()
        fresh = Bug2State.fresh(xy)
        if not bool(valid.any()):
            return fresh
        old = Bug2State(td.get("bug2_mode").reshape(n).bool(), td.get("bug2_start").reshape(n, 2).to(xy.dtype),
                        td.get("bug2_hit").reshape(n, 2).to(xy.dtype), td.get("bug2_side").reshape(n).to(xy.dtype))
        return old.where(~valid, fresh)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get(self.observation_key)
        batch = obs.shape[:-1]
        lidar = obs[..., :NUM_BEAMS].reshape(-1, NUM_BEAMS)
        pose = td.get("pose").reshape(-1, 3).to(obs.dtype)
        target = td.get("target").reshape(-1, 2).to(obs.dtype)
        state = self._state(td, pose[:, :2])
        cmd, new = bug2_step(lidar, pose, target, state, self.params, self.v_range[1])
        td.set(self.action_key, to_action(cmd, self.v_range, self.w_range, self.action_map).reshape(*batch, 2))
        td.set("bug2_valid", torch.ones(*batch, 1, dtype=torch.bool, device=obs.device))
        td.set("bug2_mode", new.following.reshape(*batch, 1))
        td.set("bug2_start", new.start.reshape(*batch, 2))
        td.set("bug2_hit", new.hit.reshape(*batch, 2))
        td.set("bug2_side", new.side.reshape(*batch, 1))
        return td


# ================================================================================================ factory
VARIANTS = ("bug2", "table")
_TABLE_KW = frozenset({"threshold", "repeat_last", "observation_key", "action_key"})
_BUG2_KW = frozenset({f.name for f in fields(Bug2Params)} | {"observation_key", "action_key"})


def make_bba(env=None, variant: str = "bug2", v_range=None, w_range=None, action_map=None, **kwargs):
    """Build the BBA with the action ranges and action map of ``env`` (``env.v_range``/``w_range``/``action_map``,
    or those of its simulator ``env.sim`` / ``env.base_env``), else the given ones, else the defaults of the env
    part (read from ``nav.envs.sim.NavSim``'s signature, so the numbers live in one place).

    ``variant``: "bug2" (default, :class:`Bug2Policy`) or "table" (:class:`BBAPolicy`, the docs/design.md §5 rule table).
    ``kwargs`` are the options of configs/evaluate.yaml ``bba:``, which holds both variants' keys: those of
    the other variant are ignored, a key of neither raises TypeError.
    """
    variant = str(variant).lower()
    if variant not in VARIANTS:
        raise ValueError(f"unknown BBA variant {variant!r}: valid are {', '.join(VARIANTS)}")
    unknown = set(kwargs) - _TABLE_KW - _BUG2_KW
    if unknown:
        raise TypeError(f"unknown BBA option(s) {sorted(unknown)}")
    defaults = _env_default_ranges()
    v = v_range if v_range is not None else _find_attr(env, "v_range")
    w = w_range if w_range is not None else _find_attr(env, "w_range")
    v, w = (v if v is not None else defaults[0]), (w if w is not None else defaults[1])
    amap = action_map if action_map is not None else (_find_attr(env, "action_map", str) or "affine")
    if variant == "table":
        return BBAPolicy(v, w, action_map=amap, **{k: x for k, x in kwargs.items() if k in _TABLE_KW})
    return Bug2Policy(v, w, action_map=amap, **{k: x for k, x in kwargs.items() if k in _BUG2_KW})


def _find_attr(env, name, kind=tuple):
    """``env``'s attribute ``name`` or that of its simulator, as ``kind``; None where none has it."""
    for obj in (env, getattr(env, "sim", None), getattr(env, "base_env", None),
                getattr(getattr(env, "base_env", None), "sim", None)):
        if obj is not None:
            val = obj.__dict__.get(name) if hasattr(obj, "__dict__") else None
            if val is not None:
                return kind(val)
    return None


def _env_default_ranges():
    try:
        import inspect

        from nav.envs.sim import NavSim

        params = inspect.signature(NavSim.__init__).parameters
        return tuple(params["v_range"].default), tuple(params["w_range"].default)
    except Exception:  # env part not importable: fall back to the docs/design.md §1 defaults
        return (-0.12, 0.15), (-1.0, 1.0)
