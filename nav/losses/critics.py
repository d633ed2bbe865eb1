"""The twin critics of SAC / PDSRL as batched matmuls with the bias fused in (``torch.baddbmm``), instead of
``torch.vmap`` over ``nn.Linear``.

torchrl's ``SACLoss`` evaluates its C critics (``num_qvalue_nets``, one stacked parameter set) with
``_vmap_qnetworkN0 = vmap(qvalue_network, (None, 0))``. Under ``vmap`` each ``F.linear`` with a batched weight and
bias becomes a batched matmul followed by a separate broadcast bias add, whose backward is one more reduction; a
profile of our SAC update against a plain one put ~3.5 ms of each update there (README "Learner speed"). Here each
layer is one ``baddbmm(bias, h, W^T)`` over the C critics: measured on the 2-core AMD VM, 1 thread, the twin
3 x 256 critic with 51 outputs at batch 256, forward + backward 6.7 ms under vmap and 5.4 ms this way.

Only a plain MLP critic (``nav.models.make_critic``: Linear and ReLU layers over cat(observation, action), the
scalar / quantile ``direct`` / Gaussian heads) is batched; any other (the ``cosine`` quantile head) keeps torchrl's
vmap (``batched_critics`` returns None). Precision follows ``nav.precision``: under bf16 autocast the hidden
layers run in bf16 with the bias cast to bf16 (``AutocastLinear``), the output layer in fp32 (``Fp32OutputLinear``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.modules import MLP


class BatchedCritics:
    """``(td, params) -> TensorDict`` with ``out_key`` of shape [C, *td.batch_size, F]: the drop-in for torchrl's
    ``SACLoss._vmap_qnetworkN0`` (whose callers read only that key). ``params``: the critic's parameters stacked
    over C (``loss.qvalue_network_params`` or its target / detached copies)."""

    def __init__(self, in_keys, out_key, layer_paths: list[tuple[str, ...]]):
        self.in_keys, self.out_key, self.layer_paths = list(in_keys), out_key, layer_paths

    def __call__(self, td: TensorDictBase, params: TensorDictBase) -> TensorDict:
        x = torch.cat([td.get(k) for k in self.in_keys], -1)  # torchrl's MLP concatenates its inputs the same way
        batch = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1])
        h = None
        last = len(self.layer_paths) - 1
        device = x.device.type
        for i, path in enumerate(self.layer_paths):
            w, b = params.get((*path, "weight")), params.get((*path, "bias"))  # [C, out, in], [C, out]
            if h is None:
                h = x.expand(w.shape[0], *x.shape)  # [C, B, in]: the same input for every critic
            if i == last:  # the output layer in fp32 (nav.precision.Fp32OutputLinear)
                with torch.autocast(device, enabled=False):
                    h = torch.baddbmm(b.unsqueeze(1), h.float(), w.transpose(1, 2))
            else:
                if torch.is_autocast_enabled(device):  # as AutocastLinear: the bias in the autocast dtype too
                    b = b.to(torch.get_autocast_dtype(device))
                h = torch.relu(torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2)))
        out = h.reshape(h.shape[0], *batch, h.shape[-1])
        return TensorDict({self.out_key: out}, batch_size=[h.shape[0], *td.batch_size], device=td.device)


def batched_critics(qvalue_network: nn.Module) -> BatchedCritics | None:
    """A ``BatchedCritics`` for ``qvalue_network`` when it is a single-output module around a torchrl ``MLP`` of
    ``nn.Linear`` (with bias) and ``nn.ReLU`` layers, else None (keep vmap)."""
    net = getattr(qvalue_network, "module", None)
    out_keys = list(getattr(qvalue_network, "out_keys", []))
    if not isinstance(net, MLP) or len(out_keys) != 1:
        return None
    paths = []
    for name, layer in net.named_children():
        if isinstance(layer, nn.Linear) and layer.bias is not None:
            paths.append(("module", name))
        elif type(layer) is not nn.ReLU:
            return None
    if not paths or not isinstance(net[-1], nn.Linear):
        return None
    return BatchedCritics(qvalue_network.in_keys, out_keys[0], paths)
