"""OmegaConf resolvers the configs use, registered when ``nav`` is imported (before Hydra composes anything).

- ``${nav.frames_for_updates:F,U}``: the frames that give the updates of F frames at utd_ratio 1 when the run
  makes U updates per frame, ``round(F / U)``. ``setup=authors`` trains at utd_ratio 0.5 with the paper's number
  of updates (S1: 30 000 updates = 60 000 frames).
- ``${nav.keeps_best:E,K}``: whether periodic evaluations every E frames keeping K (``eval.keep_policies``) leave a
  best snapshot to evaluate at the end (E > 0 and K is not ``none``). ``setup=authors`` sets ``eval.final_best`` to
  it, so that ``eval.every_frames=0`` under that setup turns the best-snapshot evaluation off instead of failing.
"""

from __future__ import annotations

from omegaconf import OmegaConf


def frames_for_updates(frames, utd_ratio) -> int:
    utd = float(utd_ratio)
    if not utd > 0:
        raise ValueError(f"optim.utd_ratio={utd_ratio!r} must be > 0")
    return int(round(float(frames) / utd))


def keeps_best(every_frames, keep_policies) -> bool:
    return int(every_frames) > 0 and str(keep_policies) != "none"


def register() -> None:
    OmegaConf.register_new_resolver("nav.frames_for_updates", frames_for_updates, replace=True)
    OmegaConf.register_new_resolver("nav.keeps_best", keeps_best, replace=True)
