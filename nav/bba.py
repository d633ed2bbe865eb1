"""The behaviour-based baseline (BBA) of the paper, as a batched TorchRL policy (SPEC §5).

The controller was read from the authors' code (SPEC §5); it is reproduced here as it is, flaws
included, because the paper's BBA column (Table I: S1 100, S2 62, S3 75, S4 73) measures exactly it.

Sectors over the 24 beams (beam ``i`` at ``15 * i`` degrees, 0 = straight ahead, + = left, indices mod 24):
front-right FR = {-2, -3, -4, -5}, front F = {-2, -1, 0, 1}, front-left FL = {1, 2, 3, 4}. A sector is
*blocked* when its minimum range is below ``threshold`` (0.54 m). Per robot and step:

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
every blocked case uses the whole table. In our MuJoCo arenas (noise-free, 4 targets) the SPEC rule scores
S1 100 / S2 0 / S3 50 / S4 50 % and the variant 100 / 100 / 50 / 75 % (paper: 100 / 62 / 75 / 73).

Per-robot memory lives in the tensordict, not in the module, so one module serves any batch and
``env.rollout`` carries it from step to step (``step_mdp`` keeps extra root keys):

* ``"bba_last"`` [N, 2] float: the previous (v, w) command in m/s, rad/s (zeros when absent);
* ``"bba_driving"`` [N, 1] bool: go-to-goal mode (False = rotating; False when absent).

Both are reset (zeros / False) for robots whose ``"is_init"`` is True (torchrl's ``InitTracker``), so an
auto-resetting loop (collector) starts every episode fresh; at a fresh ``env.reset`` the keys are absent and
default to the reset values.

The command (v, w) is mapped back to the env's action in [-1, 1]^2 by inverting the env's affine scaling
(``a = 2 (v - v_lo) / (v_hi - v_lo) - 1``), with the ranges read from the env (:func:`make_bba`), so the
BBA runs through the same evaluation code as the learned agents.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

NUM_BEAMS = 24
# Beam indices of each sector (SPEC §5), negative = to the right, taken mod 24.
FRONT_RIGHT = tuple(i % NUM_BEAMS for i in (-2, -3, -4, -5))
FRONT = tuple(i % NUM_BEAMS for i in (-2, -1, 0, 1))
FRONT_LEFT = (1, 2, 3, 4)

# Wall-follow table of SPEC §5: (FR blocked, F blocked, FL blocked) -> (v m/s, w rad/s).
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
    """(FR, F, FL) blocked flags, each [N] bool, from ranges [N, 24] (SPEC §5)."""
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
    """One BBA step for a batch of robots (pure function, SPEC §5).

    Args:
        lidar: [N, 24] ranges (m). heading: [N] heading error (rad, + = target to the left).
        last_cmd: [N, 2] previous (v, w). driving: [N] bool go-to-goal mode (True = driving).
        repeat_last: True (SPEC §5): F or FR blocked with FL clear repeats ``last_cmd``. False (a variant, not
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
    """Invert the env's affine action scaling: (v, w) -> a in [-1, 1]^2 (SPEC §1)."""
    lo = torch.tensor([v_range[0], w_range[0]], dtype=cmd.dtype, device=cmd.device)
    hi = torch.tensor([v_range[1], w_range[1]], dtype=cmd.dtype, device=cmd.device)
    return (2.0 * (cmd - lo) / (hi - lo) - 1.0).clamp(-1.0, 1.0)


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
    ):
        super().__init__()
        self.repeat_last = bool(repeat_last)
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
        td.set(self.action_key, command_to_action(cmd, self.v_range, self.w_range))
        td.set("bba_last", cmd)
        td.set("bba_driving", new_driving.reshape(*batch, 1))
        return td


def make_bba(env=None, v_range=None, w_range=None, **kwargs) -> BBAPolicy:
    """Build the BBA with the action ranges of ``env`` (``env.v_range``/``w_range``, or those of its
    simulator ``env.sim`` / ``env.base_env``), else the given ones, else the defaults of the env part
    (read from ``nav.envs.sim.NavSim``'s signature, so the numbers live in one place)."""
    defaults = _env_default_ranges()
    v = v_range if v_range is not None else _find_attr(env, "v_range")
    w = w_range if w_range is not None else _find_attr(env, "w_range")
    return BBAPolicy(v if v is not None else defaults[0], w if w is not None else defaults[1], **kwargs)


def _find_attr(env, name):
    for obj in (env, getattr(env, "sim", None), getattr(env, "base_env", None),
                getattr(getattr(env, "base_env", None), "sim", None)):
        if obj is not None:
            val = obj.__dict__.get(name) if hasattr(obj, "__dict__") else None
            if val is not None:
                return tuple(val)
    return None


def _env_default_ranges():
    try:
        import inspect

        from nav.envs.sim import NavSim

        params = inspect.signature(NavSim.__init__).parameters
        return tuple(params["v_range"].default), tuple(params["w_range"].default)
    except Exception:  # env part not importable: fall back to the SPEC §1 defaults
        return (-0.12, 0.15), (-1.0, 1.0)
