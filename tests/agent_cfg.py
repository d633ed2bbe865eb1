"""Shared by the agent tests: an agent config straight from configs/ (no Hydra), with overrides."""

from omegaconf import OmegaConf


def load_cfg(algo: str, **overrides):
    """``{"agent": configs/agent/<algo>.yaml, "optim": configs/optim/default.yaml}``; a key without a dot
    overrides ``agent.<key>``, a dotted key (``optim.lr``) is used as is.

    fp32 and eager unless overridden (``optim.precision=bf16``, ``optim.compile=...``): these tests check the
    maths to float tolerance; tests/test_precision.py covers bf16 and compilation against them."""
    cfg = OmegaConf.create(
        {"agent": OmegaConf.load(f"configs/agent/{algo}.yaml"), "optim": OmegaConf.load("configs/optim/default.yaml")}
    )
    cfg.optim.precision, cfg.optim.compile = "fp32", False
    for k, v in overrides.items():
        OmegaConf.update(cfg, k if "." in k else f"agent.{k}", v, force_add=True)
    return cfg
