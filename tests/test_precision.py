"""bf16 mixed precision and compilation of the update (``optim.precision``, ``optim.compile``; nav.precision,
nav.agents, nav.target).

bf16 changes the arithmetic, so these tests pin what must not change: fp32 master weights and optimiser state,
fp32 network outputs and losses (the categorical projection and the quantile Huber loss see fp32 inputs under
autocast), losses within a stated tolerance of the fp32 update from the same state, an agent that still learns,
and compiled updates equal to eager ones.
"""

from __future__ import annotations

import copy

import pytest
import torch
from agent_cfg import load_cfg  # tests/agent_cfg.py
from tensordict import TensorDict
from test_agents_learn import (  # tests/test_agents_learn.py; one_thread: its autouse 1-thread fixture, here too
    OBS_DIM,
    SPEC,
    bandit_batch,
    critic_output,
    one_thread,  # noqa: F401
)
from torchrl.objectives import SoftUpdate

import nav.losses.d4pg as d4pg
from nav.agents import (
    _forward,
    load_optimizer_state,
    make_agent,
    resolve_compile,
    resolve_cudagraphs,
    resolve_fused,
    update,
)
from nav.precision import AutocastLinear, Fp32OutputLinear, autocast, resolve_precision
from nav.target import FusedSoftUpdate

ALGOS = ("ddpg", "sac", "pddrl", "pdsrl")
# |loss_bf16 - loss_fp32| <= LOSS_RTOL * |loss_fp32| + LOSS_ATOL for one forward from the same state: the hidden
# layers' bf16 inputs and weights carry ~2^-9 relative error each (3 layers), outputs and losses are fp32
LOSS_RTOL, LOSS_ATOL = 0.03, 0.05


def batch(B=64, obs_dim=26, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(B, obs_dim, generator=g),
            "action": torch.rand(B, 2, generator=g) * 2 - 1,
            "steps_to_next_obs": torch.randint(1, 6, (B, 1), generator=g),
            "priority_weight": torch.rand(B, generator=g) + 0.1,
            "next": {
                "observation": torch.randn(B, obs_dim, generator=g),
                "reward": torch.randn(B, 1, generator=g) * 10,
                "terminated": torch.rand(B, 1, generator=g) < 0.1,
                "truncated": torch.zeros(B, 1, dtype=torch.bool),
                "done": torch.zeros(B, 1, dtype=torch.bool),
            },
        },
        [B],
    )


def agent_pair(algo, precision="bf16", compile_=False, **kw):
    """(fp32 eager agent, agent with ``precision`` / ``compile_``) with identical initial weights."""
    torch.manual_seed(0)
    ref = make_agent(load_cfg(algo, hidden=[64, 64], **kw), SPEC)
    settings = {"optim.precision": precision, "optim.compile": compile_}
    other = make_agent(load_cfg(algo, hidden=[64, 64], **settings, **kw), SPEC)
    other.loss_module.load_state_dict(ref.loss_module.state_dict())
    return ref, other


@pytest.mark.parametrize("algo", ALGOS)
def test_bf16_losses_match_fp32_from_the_same_state(algo):
    ref, bf = agent_pair(algo)
    assert (ref.precision, bf.precision) == ("fp32", "bf16")
    td = batch()
    torch.manual_seed(1)  # the SAC losses sample actions: same draws for both
    _, m32 = _forward(ref, td.clone())
    torch.manual_seed(1)
    _, m16 = _forward(bf, td.clone())
    for k in ("loss_actor", "loss_value"):
        a, b = float(m32[k]), float(m16[k])
        assert abs(a - b) <= LOSS_RTOL * abs(a) + LOSS_ATOL, (algo, k, a, b)
    # and bf16 did change the arithmetic (the test would pass vacuously if autocast were off)
    assert float(m32["loss_value"]) != float(m16["loss_value"])


@pytest.mark.parametrize("algo", ALGOS)
def test_bf16_keeps_fp32_masters_outputs_and_priorities(algo):
    _, bf = agent_pair(algo)
    td = batch()
    seen = {}

    def record(name):
        def hook(mod, args, out):
            seen.setdefault(name, set()).add(out.dtype)

        return hook

    loss = bf.loss_module
    critic = loss.value_network if bf.algo in ("ddpg", "pddrl") else loss.qvalue_network
    handles = []
    for mod in (*loss.actor_network.modules(), *critic.modules()):  # the functional modules the losses call
        if isinstance(mod, Fp32OutputLinear):
            handles.append(mod.register_forward_hook(record("output_layer")))
        elif isinstance(mod, AutocastLinear):
            handles.append(mod.register_forward_hook(record("hidden_layer")))
    for _ in range(3):
        assert bool(update(bf, td)["finite"])
    for h in handles:
        h.remove()
    assert seen["hidden_layer"] == {torch.bfloat16}  # autocast is on for the hidden layers (also the vmapped critics)
    assert seen["output_layer"] == {torch.float32}  # ... and off for every network's output layer
    assert all(p.dtype == torch.float32 for p in bf.params)  # master weights
    for opt in bf.optimizers.values():
        for state in opt.state.values():
            assert all(v.dtype == torch.float32 for k, v in state.items() if k != "step")
    assert all(t.dtype == torch.float32 for t in bf.loss_module.buffers() if t.is_floating_point())  # targets
    assert td["td_error"].dtype == torch.float32  # what goes back to the PER sum tree


def test_projection_and_quantile_loss_run_in_fp32_under_autocast(monkeypatch):
    dtypes = []

    def spy(fn):
        def wrapped(*args, **kwargs):
            dtypes.extend(a.dtype for a in args if torch.is_tensor(a) and a.is_floating_point())
            return fn(*args, **kwargs)

        return wrapped

    monkeypatch.setattr(d4pg, "categorical_projection", spy(d4pg.categorical_projection))
    _, pddrl = agent_pair("pddrl")
    update(pddrl, batch())
    _, pdsrl = agent_pair("pdsrl")
    pdsrl.loss_module._huber = spy(pdsrl.loss_module._huber)
    update(pdsrl, batch())
    assert len(dtypes) >= 7  # projection: probs, reward, discount, support; Huber: pred, target, taus
    assert set(dtypes) == {torch.float32}
    with autocast(torch.device("cpu"), "bf16"):  # and autocast really is on around them
        assert torch.nn.functional.linear(torch.ones(2, 3), torch.ones(4, 3)).dtype == torch.bfloat16


def test_pddrl_learns_bandit_distribution_in_bf16():
    """The fp32 bandit test of tests/test_agents_learn.py, in bf16: mean 20 and P(-10) = 1/4 come out the same."""
    torch.manual_seed(0)
    cfg = load_cfg("pddrl", hidden=[64, 64], obs_dim=OBS_DIM, **{"optim.lr": 1e-3, "optim.precision": "bf16"})
    agent = make_agent(cfg, SPEC)
    for _ in range(600):
        r = torch.where(torch.rand(256, 1) < 0.25, -10.0, 30.0)
        update(agent, bandit_batch(256, r))
    probs = critic_output(agent).softmax(-1)
    z = agent.loss_module.support
    assert (probs * z).sum(-1).mean().item() == pytest.approx(20.0, abs=1.0)
    assert probs[:, z < 10].sum(-1).mean().item() == pytest.approx(0.25, abs=0.04)


def test_compiled_kernels_equal_eager_pdsrl():
    ref, comp = agent_pair("pdsrl", precision="fp32", compile_="kernels")
    for i in range(3):
        td = batch(seed=i)
        torch.manual_seed(10 + i)
        m_ref = update(ref, td.clone())
        torch.manual_seed(10 + i)
        m_comp = update(comp, td.clone())
        torch.testing.assert_close(m_comp["loss_value"], m_ref["loss_value"], rtol=1e-4, atol=1e-4)
    for a, b in zip(ref.params, comp.params, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_compiled_update_equals_eager_and_does_not_recompile():
    """``optim.compile=update``: both halves compile with fullgraph=True (a graph break would raise), give the eager
    update's losses and weights, and compile nothing new after the first update."""
    from torch._dynamo.utils import counters

    ref, comp = agent_pair("ddpg", precision="fp32", compile_="update")
    td = batch()
    update(comp, td.clone())
    update(ref, td.clone())
    graphs = counters["stats"]["unique_graphs"]
    for i in range(1, 4):
        td = batch(seed=i)
        m_ref, m_comp = update(ref, td.clone()), update(comp, td.clone())
        torch.testing.assert_close(m_comp["loss_value"], m_ref["loss_value"], rtol=1e-4, atol=1e-4)
    assert counters["stats"]["unique_graphs"] == graphs  # no recompiles after warm-up
    for a, b in zip(ref.params, comp.params, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    targets = dict(comp.loss_module.named_buffers())
    for k, v in ref.loss_module.named_buffers():
        torch.testing.assert_close(targets[k], v, rtol=1e-4, atol=1e-5)


def test_fused_soft_update_equals_torchrl_and_survives_a_load():
    torch.manual_seed(0)
    agent = make_agent(load_cfg("sac", hidden=[16]), SPEC)
    loss = agent.loss_module
    twin = copy.deepcopy(loss)
    fused, plain = agent.target_updater, SoftUpdate(twin, tau=0.001)
    assert isinstance(fused, FusedSoftUpdate)
    with torch.no_grad():
        for p in (*loss.parameters(), *twin.parameters()):
            p.add_(1.0)  # move the sources away from the targets, identically
    fused.step()
    plain.step()
    for (k, a), (_, b) in zip(loss.named_buffers(), twin.named_buffers(), strict=True):
        torch.testing.assert_close(a, b, msg=k)
    # a checkpoint load copies into the same tensors: the fused step still moves the loss's own targets
    loss.load_state_dict(twin.state_dict())
    before = loss.target_qvalue_network_params.clone()
    with torch.no_grad():
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(1.0)
    fused.step()
    after = loss.target_qvalue_network_params.values(True, True)
    moved = [(a - b).abs().sum() for a, b in zip(after, before.values(True, True), strict=True)]
    assert all(m > 0 for m in moved)


@pytest.mark.parametrize("algo", ["sac", "pddrl"])
def test_fused_adam_equals_foreach_adam_and_shares_its_checkpoints(algo):
    """``optim.fused`` changes the kernels, not the maths: the same updates from the same state give the same
    weights and Adam moments as the multi-tensor Adam (alpha's one-scalar optimiser included)."""
    ref, other = (make_agent(load_cfg(algo, hidden=[64, 64], **{"optim.fused": f}), SPEC) for f in (False, True))
    other.loss_module.load_state_dict(ref.loss_module.state_dict())
    assert (ref.fused, other.fused) == (False, True)
    assert all(o.param_groups[0]["fused"] for o in other.optimizers.values())
    for i in range(4):
        td = batch(seed=i)
        torch.manual_seed(i)
        update(ref, td.clone())
        torch.manual_seed(i)
        update(other, td.clone())
    for a, b in zip(ref.params, other.params, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
    for name, opt in ref.optimizers.items():
        sa, sb = opt.state_dict()["state"], other.optimizers[name].state_dict()["state"]
        for k in sa:
            torch.testing.assert_close(sb[k]["exp_avg_sq"], sa[k]["exp_avg_sq"], rtol=1e-5, atol=1e-9)
    # a foreach run's checkpoint resumed with fused kernels: the moments load, this run's kernels stay
    load_optimizer_state(other, {k: o.state_dict() for k, o in ref.optimizers.items()})
    assert all(o.param_groups[0]["fused"] and not o.param_groups[0]["foreach"] for o in other.optimizers.values())
    with pytest.raises(ValueError, match="'yes'"):
        resolve_fused("yes", torch.device("cpu"))
    with pytest.raises(ValueError, match="optim.compile=update"):
        resolve_fused(True, torch.device("cpu"), "update")
    assert resolve_fused("auto", torch.device("cpu")) is True
    assert resolve_fused("auto", torch.device("cpu"), "update") is False  # traced foreach Adam instead


@pytest.mark.parametrize("algo", ["ddpg", "sac"])
def test_cudagraph_update_equals_eager_update(algo):
    """``optim.cudagraphs``: the sync-free update that CudaGraphModule records (``_graph_update``) is the eager
    update's maths: same losses, weights, targets and td_error over several steps. Checked on CPU, where
    CudaGraphModule runs the function without recording (the recording itself needs a GPU: not run here)."""
    ref, graph = agent_pair(algo, precision="fp32")
    graph.cudagraphs = True  # resolve_cudagraphs refuses a CPU learner; the function is what is tested here
    for i in range(4):
        td_ref, td_graph = batch(seed=i), batch(seed=i)
        torch.manual_seed(i)
        m_ref = update(ref, td_ref)
        torch.manual_seed(i)
        m_graph = update(graph, td_graph)
        assert bool(m_graph["finite"])
        torch.testing.assert_close(m_graph["loss_value"], m_ref["loss_value"], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(td_graph["td_error"], td_ref["td_error"], rtol=1e-5, atol=1e-6)
    from tensordict.nn import CudaGraphModule

    assert isinstance(graph.graph_fn, CudaGraphModule)  # the calls went through the wrapper
    for a, b in zip(ref.params, graph.params, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
    targets = dict(graph.loss_module.named_buffers())
    for k, v in ref.loss_module.named_buffers():
        torch.testing.assert_close(targets[k], v, rtol=1e-5, atol=1e-6)
    bad = batch(seed=9)
    bad["next", "reward"][0] = float("nan")
    assert not bool(update(graph, bad)["finite"])  # detected after the (applied) step; nav.train stops the run


@pytest.mark.skipif(not torch.cuda.is_available(), reason="records a CUDA graph: needs a GPU (experiments/gpu_check.sh)")
@pytest.mark.parametrize("algo", ["ddpg", "sac", "pdsrl"])
def test_cudagraph_update_records_and_replays_on_cuda(algo):
    """On a GPU: the recorded graph (from the third call on) replays the eager CUDA update's maths."""
    dev = torch.device("cuda")
    torch.manual_seed(0)
    ref = make_agent(load_cfg(algo, hidden=[64, 64]), SPEC, device=dev)
    graph = make_agent(load_cfg(algo, hidden=[64, 64], **{"optim.cudagraphs": True}), SPEC, device=dev)
    graph.loss_module.load_state_dict(ref.loss_module.state_dict())
    for i in range(6):
        td = batch(seed=i).to(dev)
        m_ref, m_graph = update(ref, td.clone()), update(graph, td.clone())
        assert bool(m_graph["finite"])
        if algo == "ddpg":  # deterministic: the same numbers (SAC's draws differ between the two agents' streams)
            torch.testing.assert_close(m_graph["loss_value"], m_ref["loss_value"], rtol=1e-4, atol=1e-4)
    assert graph.graph_fn.counter >= 3  # recorded, then replayed
    if algo == "ddpg":
        for a, b in zip(ref.params, graph.params, strict=True):
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5)


def test_cudagraphs_needs_cuda_and_no_skipped_updates():
    with pytest.raises(ValueError, match="needs a CUDA learner.*cpu"):
        resolve_cudagraphs(True, torch.device("cpu"))
    with pytest.raises(ValueError, match="max_nonfinite_updates=0"):
        resolve_cudagraphs(True, torch.device("cuda"), {"max_nonfinite_updates": 3})
    with pytest.raises(ValueError, match="'yes'"):
        resolve_cudagraphs("yes", torch.device("cuda"))
    assert resolve_cudagraphs(True, torch.device("cuda"), {"max_nonfinite_updates": 0}) is True
    assert resolve_cudagraphs(False, torch.device("cpu")) is False


def test_bad_precision_or_compile_is_named():
    with pytest.raises(ValueError, match="'fp16'"):
        resolve_precision("fp16", torch.device("cpu"))
    with pytest.raises(ValueError, match="'fast'"):
        resolve_compile("fast", torch.device("cpu"))
    assert resolve_precision("fp32", torch.device("cpu")) == "fp32"
    assert resolve_compile(False, torch.device("cpu")) == (None, False)
    assert resolve_compile(True, torch.device("cpu")) == ("update", False)
