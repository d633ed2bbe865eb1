"""Learner throughput: updates/s of the four agents at batch 256, next to a plain-torch SAC update.

Usage: python experiments/bench_learner.py [--quick] [--batch 256] [--devices cpu,cuda]

For each device (CPU with 1 and 2 intra-op threads; CUDA when present) it times ``nav.agents.update`` for
ddpg, sac, pddrl, pdsrl (paper-size nets, 3 x 256, synthetic n-step batches) and ``PlainSAC.update``, a
self-contained SAC update written in plain torch below (same networks, twin critics, auto alpha, l2 critic
loss, soft target update with fused ``torch._foreach_lerp_``; torch's default Adam, CleanRL-style) measured
in the same run. Updates/s are the best of several interleaved rounds; ``sac_ours_over_plain`` is the median
over rounds of ours / plain timed back to back (robust to the speed drifts of a shared machine). The last
line is one JSON object with every figure (target: sac_ours_over_plain >= 0.95).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from nav.agents import make_agent, update  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OBS, ACT = 26, 2


def load_cfg(algo: str):
    return OmegaConf.create(
        {
            "agent": OmegaConf.load(ROOT / f"configs/agent/{algo}.yaml"),
            "optim": OmegaConf.load(ROOT / "configs/optim/default.yaml"),
        }
    )


def batch(B: int, device, n_steps: int = 5) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict(
        {
            "observation": torch.randn(B, OBS, generator=g),
            "action": torch.rand(B, ACT, generator=g) * 2 - 1,
            "steps_to_next_obs": torch.randint(1, n_steps + 1, (B, 1), generator=g),
            "priority_weight": torch.rand(B, generator=g),
            "next": {
                "observation": torch.randn(B, OBS, generator=g),
                "reward": torch.randn(B, 1, generator=g) * 10,
                "terminated": torch.rand(B, 1, generator=g) < 0.05,
                "truncated": torch.zeros(B, 1, dtype=torch.bool),
                "done": torch.zeros(B, 1, dtype=torch.bool),
            },
        },
        [B],
    ).to(device)


# ------------------------------------------------------------------------------------------ plain torch SAC
def mlp(i, o, h=(256, 256, 256)):
    layers, d = [], i
    for w in h:
        layers += [nn.Linear(d, w), nn.ReLU()]
        d = w
    return nn.Sequential(*layers, nn.Linear(d, o))


class PlainSAC:
    """Reference SAC update in plain torch (Haarnoja et al. 2018 v2, CleanRL-style), same maths as ours."""

    def __init__(self, device, gamma=0.99, tau=1e-3, lr=5e-4, target_entropy=-2.0):
        self.actor = mlp(OBS, 2 * ACT).to(device)
        self.q1, self.q2 = mlp(OBS + ACT, 1).to(device), mlp(OBS + ACT, 1).to(device)
        self.q1_t, self.q2_t = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        for p in [*self.q1_t.parameters(), *self.q2_t.parameters()]:
            p.requires_grad_(False)
        self.log_alpha = torch.zeros((), device=device, requires_grad=True)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.opt_q = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=lr)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=lr)
        self.gamma, self.tau, self.target_entropy = gamma, tau, target_entropy
        self.src = [*self.q1.parameters(), *self.q2.parameters()]
        self.tgt = [*self.q1_t.parameters(), *self.q2_t.parameters()]

    def sample(self, obs):
        loc, raw = self.actor(obs).chunk(2, -1)
        log_std = -5.0 + 3.5 * (torch.tanh(raw) + 1)
        std = log_std.exp()
        u = loc + std * torch.randn_like(loc)
        a = torch.tanh(u)
        logp = (-0.5 * ((u - loc) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        logp = logp - (2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(-1)
        return a, logp

    def update(self, td):
        obs, act = td["observation"], td["action"]
        nobs, r = td["next", "observation"], td["next", "reward"].squeeze(-1)
        w = td["priority_weight"]
        w = w / w.max()  # PER weights on the critic only, normalised by the batch max (as nav.losses.common)
        disc = self.gamma ** td["steps_to_next_obs"].squeeze(-1).float() * (~td["next", "terminated"].squeeze(-1)).float()
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            na, nlogp = self.sample(nobs)
            x = torch.cat([nobs, na], -1)
            nq = torch.min(self.q1_t(x), self.q2_t(x)).squeeze(-1) - alpha * nlogp
            y = r + disc * nq
        x = torch.cat([obs, act], -1)
        q1, q2 = self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)
        loss_q = (((q1 - y) ** 2 + (q2 - y) ** 2) * w).mean()
        td_error = torch.max((q1 - y).abs(), (q2 - y).abs()).detach()
        a, logp = self.sample(obs)
        for p in self.src:
            p.requires_grad_(False)
        xa = torch.cat([obs, a], -1)
        qa = torch.min(self.q1(xa), self.q2(xa)).squeeze(-1)
        for p in self.src:
            p.requires_grad_(True)
        loss_pi = (alpha * logp - qa).mean()
        loss_alpha = (-self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        for o in (self.opt_q, self.opt_actor, self.opt_alpha):
            o.zero_grad(set_to_none=True)
        (loss_q + loss_pi + loss_alpha).backward()
        for o in (self.opt_q, self.opt_actor, self.opt_alpha):
            o.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.tgt, self.src, self.tau)
        td.set("td_error", td_error)
        return loss_q.detach()


# ------------------------------------------------------------------------------------------------- timing
def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def best_rate(fns: dict, n: int, repeats: int, device) -> tuple[dict, list[dict]]:
    """Interleave the candidates, `repeats` rounds of `n` calls each; best updates/s per candidate, and every
    round's rates (adjacent timings: their ratios cancel the slow speed drifts of a shared machine)."""
    best, rounds = dict.fromkeys(fns, 0.0), []
    for _ in range(repeats):
        rates = {}
        for name, fn in fns.items():
            sync(device)
            t = time.perf_counter()
            for _ in range(n):
                fn()
            sync(device)
            rates[name] = n / (time.perf_counter() - t)
            best[name] = max(best[name], rates[name])
        rounds.append(rates)
    return best, rounds


def bench_device(device: torch.device, B: int, n: int, repeats: int) -> dict:
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,))
    fns = {}
    for algo in ("ddpg", "sac", "pddrl", "pdsrl"):
        agent = make_agent(load_cfg(algo), spec, device=device)
        td = batch(B, device)
        fns[algo] = lambda agent=agent, td=td: update(agent, td)
    plain = PlainSAC(device)
    td_plain = batch(B, device)
    fns["sac_plain"] = lambda: plain.update(td_plain)
    for fn in fns.values():  # warm-up (allocator, lazy init, cuBLAS)
        for _ in range(5):
            fn()
    rates, rounds = best_rate(fns, n, repeats, device)
    out = {k: round(v, 2) for k, v in rates.items()}
    # the ratio of record: median over rounds of ours / plain timed back to back
    out["sac_ours_over_plain"] = round(statistics.median(r["sac"] / r["sac_plain"] for r in rounds), 3)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (few updates, 2 repeats)")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--devices", default="cpu1,cpu2,cuda", help="comma list of cpu1, cpu2, cuda")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    n, repeats = (10, 3) if args.quick else (20, 12)
    results = {"batch": args.batch, "torch": torch.__version__}
    for dev in args.devices.split(","):
        if dev.startswith("cpu"):
            threads = int(dev[3:] or 1)
            torch.set_num_threads(threads)
            r = bench_device(torch.device("cpu"), args.batch, n, repeats)
            key = f"cpu_{threads}t"
        elif dev == "cuda":
            if not torch.cuda.is_available():
                continue
            r = bench_device(torch.device("cuda"), args.batch, max(n, 50), repeats)
            key = "cuda"
        else:
            raise SystemExit(f"unknown device {dev!r}")
        results[key] = r
        print(key, r, flush=True)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
