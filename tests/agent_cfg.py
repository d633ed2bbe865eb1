"""Shared by the agent tests: an agent config straight from configs/ (no Hydra), with overrides."""

from omegaconf import OmegaConf


def load_cfg(algo: str, **overrides):
    """``{"agent": configs/agent/<algo>.yaml, "optim": configs/optim/default.yaml}``; a key without a dot
    overrides ``agent.<key>``, a dotted key (``optim.lr``) is used as is."""
    cfg = OmegaConf.create(
        {"agent": OmegaConf.load(f"configs/agent/{algo}.yaml"), "optim": OmegaConf.load("configs/optim/default.yaml")}
    )
    for k, v in overrides.items():
        OmegaConf.update(cfg, k if "." in k else f"agent.{k}", v, force_add=True)
    return cfg
