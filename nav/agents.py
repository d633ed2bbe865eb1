"""Agent factory: policies, loss, target updater and optimisers for ddpg | sac | pddrl | pdsrl (SPEC §4).

``make_agent(cfg, action_spec, device)`` reads ``cfg.agent`` (configs/agent/<name>.yaml) and ``cfg.optim``
(configs/optim/default.yaml). The -P variants (prioritized replay) are the same agents: nothing here
depends on the replay config; the losses read "priority_weight" when the batch has it (critic loss only,
normalised by its batch maximum: ``nav.losses.common.CriticPriorityWeightMixin``) and always write
"td_error" [B].

``agent.final_layer_init`` (3e-3 in every agent config; missing = 3e-3, null / 0 = torch's default init):
the last layer of every actor and critic is drawn from U(+-3e-3) (Lillicrap et al. 2016; ``nav.models``).

``update(agent, batch)``: one gradient step of every optimiser on one batch + ``target_updater.step()``.
The losses are built so that each gradient reaches only its own parameters (the actor losses read detached
critic params, the critic targets are computed under no_grad, alpha's loss reads a detached log-prob; the
tests check it), so one backward of the summed losses equals separate backwards, at the cost of one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.objectives import SoftUpdate, ValueEstimators

from nav.exploration import make_ou_module
from nav.losses import D4PGLoss, DSACLoss, NavDDPGLoss, NavSACLoss
from nav.models import (
    FINAL_LAYER_INIT,
    make_critic,
    make_deterministic_actor,
    make_gaussian_actor,
    make_quantile_critic,
    unbatched_action_spec,
)

ALGOS = ("ddpg", "sac", "pddrl", "pdsrl")


@dataclass
class Agent:
    name: str
    algo: str
    policy_explore: TensorDictModule
    policy_eval: TensorDictModule
    loss_module: torch.nn.Module
    target_updater: SoftUpdate
    optimizers: dict[str, torch.optim.Optimizer]
    n_steps: int
    gamma: float
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    grad_clip: float | None = None
    exploration_module: torch.nn.Module | None = None  # the OU module (ddpg/pddrl), for .step() if annealed
    params: list = field(default_factory=list)  # every optimised tensor (update() checks their gradients)


def _get(node, key, default=None):
    val = node.get(key, default) if node is not None else default
    return default if val is None else val


def make_agent(cfg: DictConfig, action_spec, device="cpu", obs_dim: int | None = None) -> Agent:
    """Build the agent named by ``cfg.agent.algo``.

    ``obs_dim``: observation size; defaults to ``cfg.agent.obs_dim`` (26, SPEC §2). ``action_spec``: a torchrl
    Bounded spec, possibly with env batch dims ([N, 2]); only its trailing dim and bounds are used.
    """
    a = cfg.agent
    o = cfg.optim if "optim" in cfg else OmegaConf.create({})
    algo = str(a.algo)
    if algo not in ALGOS:
        raise ValueError(f"unknown agent algo {algo!r}: expected one of {ALGOS}")
    device = torch.device(device)
    spec = unbatched_action_spec(action_spec, device)
    act_dim = spec.shape[-1]
    obs_dim = int(obs_dim if obs_dim is not None else _get(a, "obs_dim", 26))
    hidden = list(a.hidden)
    gamma = float(a.gamma)
    n_steps = int(_get(a, "n_steps", 1))
    fli = a.get("final_layer_init", FINAL_LAYER_INIT)  # final-layer U(+-fli) init (nav.models)
    fli = float(fli) if fli else None  # null / 0: torch's default init

    exploration = None
    if algo in ("ddpg", "pddrl"):
        actor = make_deterministic_actor(obs_dim, act_dim, hidden, device, fli)
        exploration = make_ou_module(
            spec,
            theta=float(_get(a, "ou_theta", 0.15)),
            sigma=float(_get(a, "ou_sigma", 0.3)),
            dt=float(_get(a, "ou_dt", 1.0)),
            sigma_min=a.get("ou_sigma_min", None),
            eps_init=float(_get(a, "ou_eps_init", 1.0)),
            eps_end=float(_get(a, "ou_eps_end", 1.0)),
            annealing_num_steps=int(_get(a, "ou_annealing_steps", 1000)),
            device=device,
        )
        policy_explore = TensorDictSequential(actor, exploration)
        policy_eval = actor
        if algo == "ddpg":
            critic = make_critic(obs_dim, act_dim, hidden, 1, device, fli)
            loss = NavDDPGLoss(
                actor,
                critic,
                loss_function=str(_get(a, "loss_function", "l2")),
                delay_actor=bool(_get(a, "delay_actor", True)),
                delay_value=True,
                preact_l2=float(_get(a, "preact_l2", 0.0)),
            )
        else:
            num_atoms = int(_get(a, "num_atoms", 51))
            critic = make_critic(obs_dim, act_dim, hidden, num_atoms, device, fli)
            loss = D4PGLoss(
                actor,
                critic,
                v_min=float(_get(a, "v_min", -20.0)),
                v_max=float(_get(a, "v_max", 200.0)),
                num_atoms=num_atoms,
                delay_actor=bool(_get(a, "delay_actor", True)),
                preact_l2=float(_get(a, "preact_l2", 0.0)),
            )
        groups = {"actor": loss.actor_network_params, "critic": loss.value_network_params}
    else:
        actor, mean_actor = make_gaussian_actor(
            obs_dim,
            spec,
            hidden,
            float(_get(a, "log_std_min", -5.0)),
            float(_get(a, "log_std_max", 2.0)),
            device,
            fli,
            eval_action=str(_get(a, "eval_action", "median")),
        )
        policy_explore = actor
        policy_eval = mean_actor
        sac_kwargs = dict(
            num_qvalue_nets=int(_get(a, "num_qvalue_nets", 2)),
            alpha_init=float(_get(a, "alpha_init", 1.0)),
            min_alpha=a.get("min_alpha", None),
            max_alpha=a.get("max_alpha", None),
            fixed_alpha=bool(_get(a, "fixed_alpha", False)),
            target_entropy=float(_get(a, "target_entropy", -float(act_dim))),
            action_spec=spec,
            deactivate_vmap=not bool(_get(a, "vmap_critics", True)),
        )
        if algo == "sac":
            critic = make_critic(obs_dim, act_dim, hidden, 1, device, fli)
            loss = NavSACLoss(actor, critic, loss_function=str(_get(a, "loss_function", "l2")), **sac_kwargs)
        else:
            variant = str(_get(a, "variant", "quantile"))
            nq = int(_get(a, "num_quantiles", 51))
            if variant == "quantile":
                head, n_cos = str(_get(a, "head", "direct")), int(_get(a, "n_cos", 64))
                critic = make_quantile_critic(obs_dim, act_dim, hidden, nq, head, n_cos, device, fli)
            else:
                critic = make_critic(obs_dim, act_dim, hidden, 2, device, fli)
            loss = DSACLoss(
                actor,
                critic,
                variant=variant,
                num_quantiles=nq,
                kappa=float(_get(a, "kappa", 1.0)),
                target_min=str(_get(a, "target_min", "elementwise")),
                tau_b=float(_get(a, "tau_b", 0.005)),
                bound_xi=float(_get(a, "bound_xi", 3.0)),
                **sac_kwargs,
            )
        groups = {"actor": loss.actor_network_params, "critic": loss.qvalue_network_params}
        if not sac_kwargs["fixed_alpha"]:
            groups["alpha"] = [loss.log_alpha]

    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    target_updater = SoftUpdate(loss, tau=float(a.tau))

    lr = float(_get(o, "lr", 5e-4))
    lrs = {
        "actor": float(_get(o, "lr_actor", lr)),
        "critic": float(_get(o, "lr_critic", lr)),
        "alpha": float(_get(o, "lr_alpha", lr)),
    }
    optimizers = {}
    for name, params in groups.items():
        plist = list(params.values(True, True)) if isinstance(params, TensorDictBase) else list(params)
        plist = [p for p in plist if p.requires_grad]  # drop buffers (e.g. the cosine head's basis)
        optimizers[name] = torch.optim.Adam(
            plist,
            lr=lrs[name],
            eps=float(_get(o, "eps", 1e-8)),
            weight_decay=float(_get(o, "weight_decay", 0.0)) if name != "alpha" else 0.0,
            # multi-tensor Adam: same maths, one C++ call per op instead of a Python loop over the ~20 parameter
            # tensors (torch picks it by default only on CUDA); +5-10 % updates/s on CPU (bench_learner)
            foreach=bool(_get(o, "foreach", True)),
        )
    grad_clip = o.get("grad_clip", None)
    return Agent(
        name=str(_get(a, "name", algo)),
        algo=algo,
        policy_explore=policy_explore,
        policy_eval=policy_eval,
        loss_module=loss,
        target_updater=target_updater,
        optimizers=optimizers,
        n_steps=n_steps,
        gamma=gamma,
        device=device,
        grad_clip=None if grad_clip is None else float(grad_clip),
        exploration_module=exploration,
        params=[p for opt in optimizers.values() for g in opt.param_groups for p in g["params"]],
    )


def update(agent: Agent, batch: TensorDictBase) -> TensorDict:
    """One gradient step of every optimiser + one soft target update; writes "td_error" [B] into ``batch``.

    Returns detached scalar metrics: loss_actor, loss_value, (loss_alpha, alpha, entropy for sac/pdsrl),
    q_mean / target_q_mean where the loss reports them, td_error_mean, and ``finite`` (bool): False when a loss
    or a gradient was NaN/inf, in which case no optimiser step and no target update were made.
    """
    work = batch if batch.device == agent.device else batch.to(agent.device)
    losses = agent.loss_module(work)
    total = sum(v for k, v in losses.items() if k.startswith("loss_"))
    for opt in agent.optimizers.values():
        opt.zero_grad(set_to_none=True)
    total.backward()
    # A NaN/inf loss or gradient must not reach the weights: Adam would spread it to every parameter and the run
    # would go on, reporting garbage. Check once per update (one host sync), skip the step if anything is bad.
    grads = [p.grad for p in agent.params if p.grad is not None]
    finite = bool(torch.isfinite(torch.stack([total.detach(), *torch._foreach_norm(grads)])).all())
    if finite:
        if agent.grad_clip is not None:
            for opt in agent.optimizers.values():
                torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]], agent.grad_clip)
        for opt in agent.optimizers.values():
            opt.step()
        agent.target_updater.step()
    else:
        for opt in agent.optimizers.values():
            opt.zero_grad(set_to_none=True)
    if work is not batch:
        batch.set("td_error", work.get("td_error").to(batch.device))
    metrics = {}
    with torch.no_grad():
        for k, v in losses.items():
            if k in ("td_error", "pred_value", "target_value"):
                continue
            k = "loss_value" if k == "loss_qvalue" else k
            metrics[k] = v.detach().float().mean()
        metrics["td_error_mean"] = work.get("td_error").detach().float().mean()
        if "pred_value" in losses.keys():
            metrics["q_mean"] = losses["pred_value"].detach().mean()
            metrics["target_q_mean"] = losses["target_value"].detach().mean()
    metrics["finite"] = torch.tensor(finite)
    return TensorDict(metrics, batch_size=[])
