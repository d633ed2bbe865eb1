"""Mixed precision and compilation settings of the learner (``optim.precision``, ``optim.compile``).

bf16 mixed precision, done as in Micikevicius et al. 2018 / torch's AMP recipe, adapted to bf16 (no loss scaling
needed: bf16 has fp32's exponent range):
- fp32 master weights and optimiser state: the parameters are never cast in place; ``torch.autocast`` casts
  them per matmul (and caches the cast inside one autocast region);
- autocast for the network forwards only (``nav.agents.update`` enters it around the loss module's forward,
  the backward runs outside it, as torch's AMP recipe prescribes);
- every network's *output layer* runs in fp32 (``Fp32OutputLinear``): its inputs are upcast and autocast is
  off inside it. So Q-values, quantiles, atom logits, loc / log-std leave the networks in fp32 and everything
  downstream (the categorical projection, log-softmax, the quantile Huber loss, log-probs, the alpha loss, the
  soft target update) is fp32. Why the output layer too: a bf16 result has an 8-bit mantissa, so a Q-value of
  150 would be rounded to a multiple of 1, the size of the differences between actions the critic must tell
  apart; the output layer is 256 x (1..51) and costs little in fp32;
- the replay buffer holds fp32 only (nothing in it passes through autocast); acting (collection, evaluation)
  stays fp32.

Where bf16 pays: CPUs with AMX or AVX512-BF16 (oneDNN runs bf16 matmuls there at 4-8x fp32) and CUDA GPUs
with bf16 support. Elsewhere bf16 is emulated and slower, so ``precision: auto`` picks fp32 there.
"""

from __future__ import annotations

import contextlib
import functools

import torch
import torch.nn.functional as F
from torch import nn

PRECISIONS = ("auto", "bf16", "fp32")


@functools.cache
def cpu_has_bf16() -> bool:
    """True when this CPU has bf16 matrix/vector units (the Linux ``amx_bf16`` or ``avx512_bf16`` flags)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return bool({"amx_bf16", "avx512_bf16"} & flags)
    except OSError:
        pass
    return False


def resolve_precision(precision: str, device: torch.device) -> str:
    """``auto`` -> "bf16" on CUDA with bf16 support or on a CPU with AMX / AVX512-BF16, else "fp32"."""
    precision = str(precision)
    if precision not in PRECISIONS:
        raise ValueError(f"optim.precision={precision!r} is not one of {PRECISIONS}")
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if device.type == "cpu" and cpu_has_bf16() else "fp32"


def autocast(device: torch.device, precision: str):
    """The autocast region of the learner's network forwards: bf16 autocast, or a no-op for fp32."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


class Fp32OutputLinear(nn.Linear):
    """An ``nn.Linear`` that always computes in fp32: upcasts its input, autocast off inside.

    Same parameters and state-dict keys as ``nn.Linear`` (``fp32_output`` swaps the class of an existing layer),
    so checkpoints written before it load unchanged. Outside autocast it *is* ``nn.Linear`` (the upcast of an
    fp32 input is a no-op).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return F.linear(x.float(), self.weight, self.bias)


class AutocastLinear(nn.Linear):
    """An ``nn.Linear`` that re-enters the ambient autocast inside its own forward.

    Why: torchrl runs the twin critics of SAC / PDSRL under ``torch.vmap`` over their stacked parameters
    (``SACLoss._vmap_qnetworkN0``), and there autocast does not apply to ``F.linear`` with a batched fp32 bias
    (torch 2.14.1: the output, and so the matmul, stays fp32; without a bias, or with a bf16 one, it is bf16).
    So under autocast the bias is cast to the autocast dtype here (the cast is differentiable: the fp32 master
    bias gets its gradient); the weight is cast by autocast as usual. Outside autocast it is ``nn.Linear``; same
    parameters and state-dict keys.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        device = x.device.type
        if self.bias is None or not torch.is_autocast_enabled(device):
            return F.linear(x, self.weight, self.bias)
        return F.linear(x, self.weight, self.bias.to(torch.get_autocast_dtype(device)))


def autocast_hidden(module: nn.Module) -> nn.Module:
    """Every plain ``nn.Linear`` of ``module`` (the hidden layers; call ``fp32_output`` on the output layer
    first) becomes an ``AutocastLinear``. Returns ``module``."""
    for layer in module.modules():
        if type(layer) is nn.Linear:
            layer.__class__ = AutocastLinear
    return module


def fp32_output(layer: nn.Linear) -> nn.Linear:
    """Make ``layer`` (an output layer) compute in fp32 under autocast; returns it. See ``Fp32OutputLinear``."""
    if type(layer) is not nn.Linear:
        raise TypeError(f"expected an nn.Linear, got {type(layer).__name__}")
    layer.__class__ = Fp32OutputLinear
    return layer
