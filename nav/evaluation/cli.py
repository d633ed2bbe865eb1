"""``python -m nav.evaluate``: the docs/design.md §6 evaluation protocol for the BBA and for trained checkpoints (CLI).

    python -m nav.evaluate agent=bba scenario=s1
    python -m nav.evaluate checkpoint=outputs/<run dir or .pt> scenario=s3      # scenario may differ from training
    python -m nav.evaluate agent=bba scenario=/path/to/my.xml eval.trials_per_target=3 env.range_noise_std=0

This module composes ``configs/evaluate.yaml``, loads the policy (``load_eval_policy``), picks the env knobs
(``env_defaults`` < the checkpoint's training knobs < ``env:`` overrides; for agent=bba the defaults give the
paper's 0.01 m lidar noise) and runs ``nav.evaluation.protocol.evaluate_policy``, which writes ``trials.csv``,
``summary.json``, ``trajectories.npz`` and ``eval.rrd`` into the run dir (Hydra's, or ``out_dir``). The last
stdout line is the summary as one JSON object. It also sets torch's intra-op threads once at start-up
(``num_threads``), which the protocol itself never does (it runs inside training processes too).

Imports run one way: this CLI -> ``nav.evaluation.protocol`` -> ``nav.envs``; ``nav.envs.knobs`` maps configs to knobs.
"""

from __future__ import annotations

import json
import pathlib

from nav.cli import pop_debug_flag, user_errors
from nav.envs.knobs import setup_name, train_env_knobs
from nav.evaluation.protocol import BBASpec, evaluate_policy, jsonable
from nav.resources import config_dir

CONFIG_FILE = config_dir() / "evaluate.yaml"


# ------------------------------------------------------------------------------------------ checkpoints
def load_eval_policy(checkpoint, device="cpu"):
    """(policy_eval, train cfg, meta) from a run dir or .pt via ``nav.checkpoint.load_policy``.

    Errors are re-raised with the path and the reason (missing file, corrupt file, foreign checkpoint).
    """
    from omegaconf import OmegaConf

    from nav.checkpoint import load_policy, resolve_checkpoint_path, run_dir_of

    exported = _exported_dir(checkpoint)
    if exported is not None:
        return load_exported_policy(exported)
    path = resolve_checkpoint_path(checkpoint)  # CheckpointError (a ValueError) naming the path when missing
    policy, cfg = load_policy(path, device=device)
    cfg_d = OmegaConf.to_container(cfg, resolve=True) if not isinstance(cfg, dict) else cfg
    agent = cfg_d.get("agent", {}) or {}
    run_dir = run_dir_of(path)
    meta = {
        "agent": agent.get("name", "policy"),
        "approach": agent.get("name", "policy"),
        "algo": agent.get("algo"),
        "checkpoint": str(path),
        "run_dir": str(run_dir),
        "train_scenario": str((cfg_d.get("scenario") or {}).get("name")),
        "seed": cfg_d.get("seed"),
        "setup": setup_name(cfg_d),  # the report groups by it
        "actor": str((cfg_d.get("eval") or {}).get("actor") or "online"),  # load_policy's "auto": the run's own
    }
    return policy, cfg_d, meta


def _exported_dir(checkpoint) -> pathlib.Path | None:
    """The export dir (``nav.export``: actor.ts + policy.json) that ``checkpoint`` names, or None."""
    p = pathlib.Path(str(checkpoint))
    d = p.parent if p.name in ("actor.ts", "policy.json") else p
    return d if (d / "policy.json").is_file() and (d / "actor.ts").is_file() else None


def load_exported_policy(export_dir: pathlib.Path):
    """(policy, train cfg, meta) of an exported actor (``nav.export``'s actor.ts + policy.json): what a clone of the
    repository has for the committed runs (``results/train/<approach>/<scenario>/seed0/export``). The env knobs come
    from the run's ``config.yaml`` beside the export dir; without one, from the action contract in policy.json."""
    import json

    import torch
    import yaml
    from tensordict.nn import TensorDictModule

    info = json.loads((export_dir / "policy.json").read_text())
    try:
        net = torch.jit.load(str(export_dir / info.get("files", {}).get("torchscript", "actor.ts")), map_location="cpu")
    except RuntimeError as e:
        raise ValueError(f"{export_dir / 'actor.ts'} is not a TorchScript actor: {str(e).splitlines()[0]}") from e
    policy = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    run_dir = export_dir.parent
    cfg_path = next((c for c in (run_dir / "config.yaml", run_dir / ".hydra" / "config.yaml") if c.is_file()), None)
    if cfg_path is not None:
        cfg_d = yaml.safe_load(cfg_path.read_text()) or {}
    else:  # the action contract alone: the map and ranges; the radii and noise stay evaluate.yaml's defaults
        act = info.get("action", {}).get("scaling", {})
        w = act.get("w", {}).get("range", [-1.0, 1.0])
        cfg_d = {"agent": {"name": info.get("agent"), "algo": info.get("algo")}, "scenario": {
            "name": info.get("train_scenario")}, "env_partial": {
            "v_range": act.get("v", {}).get("range"), "w_max": max(abs(w[0]), abs(w[1])),
            "action_map": info.get("action", {}).get("map", "affine")}}
    agent = cfg_d.get("agent", {}) or {}
    meta = {"agent": agent.get("name") or info.get("agent") or "policy",
            "approach": agent.get("name") or info.get("agent") or "policy", "algo": agent.get("algo"),
            "setup": setup_name(cfg_d), "actor": info.get("actor", "online"),
            "checkpoint": str(export_dir / "actor.ts"), "run_dir": str(run_dir),
            "train_scenario": str((cfg_d.get("scenario") or {}).get("name") or info.get("train_scenario")),
            "seed": cfg_d.get("seed")}
    return policy, cfg_d, meta


def _env_overrides(env: dict) -> dict:
    """evaluate.yaml ``env:`` / ``env_defaults:`` entries -> make_env keywords (nulls dropped), plus the training
    config's ``w_max`` spelling."""
    out = {k: v for k, v in (env or {}).items() if v is not None}
    if "w_max" in out:
        w = float(out.pop("w_max"))
        out["w_range"] = (-w, w)
    for k in ("v_range", "w_range"):
        if k in out:
            out[k] = tuple(float(x) for x in out[k])
    return out


def _policy_and_knobs(c: dict) -> tuple[object, dict, dict]:
    """(policy, env knobs, meta) of an evaluate.yaml config: a checkpoint's policy and training knobs, or the BBA."""
    knobs = _env_overrides(c.get("env_defaults"))
    if c.get("checkpoint"):
        policy, train_cfg, meta = load_eval_policy(c["checkpoint"], device=c.get("device", "cpu"))
        knobs.update(train_env_knobs(train_cfg) if train_cfg.get("env") else
                     _env_overrides(train_cfg.get("env_partial")))  # an export without its run's config.yaml
    else:
        agent = str(c.get("agent") or "bba").lower()
        if agent != "bba":
            raise ValueError(f"agent={agent!r}: only agent=bba runs without a checkpoint; pass checkpoint=<run dir or .pt>")
        bba_kw = dict(c.get("bba") or {})
        policy = BBASpec(**bba_kw)
        meta = {"agent": "bba", "approach": "bba", "algo": "bba", "checkpoint": None, "train_scenario": None, "bba": bba_kw}
    knobs.update(_env_overrides(c.get("env")))
    return policy, knobs, meta


# ------------------------------------------------------------------------------------------ CLI
def _print_summary(summary: dict) -> None:
    def f(x, nd=2):
        return "n/a" if x is None else f"{x:.{nd}f}"

    print(
        f"[nav.evaluate] {summary.get('approach')} on {summary.get('scenario')}: {summary['trials']} trials  "
        f"success {summary['success']:.1f}%  collision {summary['collision']:.1f}%  timeout {summary['timeout']:.1f}%  "
        f"path {f(summary['mean_path_length'])} m  steps-to-goal {f(summary['mean_steps_to_goal'], 1)}  "
        f"lidar noise {summary['env']['range_noise_std']:g} m"
    )
    for t in summary["per_target"]:
        print(f"  target {t['target_index']} {t['target']}: success {t['success']:.0f}%  collision {t['collision']:.0f}%")


def _out_dir(c: dict) -> str:
    if c.get("out_dir") is not None:
        return c["out_dir"]
    try:
        from hydra.core.hydra_config import HydraConfig

        return HydraConfig.get().runtime.output_dir
    except Exception:
        return "outputs/eval"


def run(cfg) -> dict:
    """Evaluate according to a composed configs/evaluate.yaml (see ``main``); returns the summary."""
    from omegaconf import OmegaConf

    c = OmegaConf.to_container(cfg, resolve=True)
    out_dir = _out_dir(c)
    policy, knobs, meta = _policy_and_knobs(c)
    ev = c.get("eval") or {}
    seed = int(c.get("seed", 0))
    train_seed = meta.get("seed")
    meta["seed"] = int(train_seed) if train_seed is not None else seed  # identifies the run in the report
    meta["out_dir"] = str(out_dir)
    _, summary = evaluate_policy(
        policy,
        str(c["scenario"]),
        trials_per_target=int(ev.get("trials_per_target", 25)),
        seed=seed,
        device=c.get("device", "cpu"),
        record=pathlib.Path(out_dir) / "eval.rrd" if ev.get("record", True) else None,
        out_dir=out_dir,
        meta=meta,
        record_lidar=str(ev.get("record_lidar", "per_target")),
        **knobs,
    )
    _print_summary(summary)
    print(json.dumps(jsonable({k: v for k, v in summary.items() if k != "per_target"})))
    return summary


def register_config():
    """configs/evaluate.yaml is the primary config, stored in Hydra's ConfigStore rather than searched in
    configs/: there ``agent`` and ``scenario`` are config groups of training, which would turn
    ``agent=bba`` / ``scenario=/my.xml`` into group overrides. Here they are plain values."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    ConfigStore.instance().store(name="evaluate", node=OmegaConf.load(CONFIG_FILE))
    if not OmegaConf.has_resolver("nav_label"):
        OmegaConf.register_new_resolver("nav_label", _label)
    if not OmegaConf.has_resolver("nav_run_dir"):
        OmegaConf.register_new_resolver("nav_run_dir", lambda out, default: str(out) if out not in (None, "", "None") else default)
    if not OmegaConf.has_resolver("nav_who"):
        OmegaConf.register_new_resolver("nav_who", lambda agent, ckpt: _label(_ckpt_label(ckpt)) if ckpt else _label(agent))


def _label(s) -> str:
    """A path-safe short name: a scenario name, or the stem of an MJCF / checkpoint path."""
    return pathlib.Path(str(s)).stem if s not in (None, "") else "none"


def _ckpt_label(ckpt) -> str:
    """The run dir's name; a policy snapshot's adds its own (``seed1_best``: not the run's final policy)."""
    from nav.checkpoint import run_dir_of

    p = pathlib.Path(str(ckpt))
    if p.suffix != ".pt":
        return p.name
    return f"{run_dir_of(p).name}_{p.stem}" if p.parent.name == "eval_policies" else run_dir_of(p).name


def main() -> None:
    import hydra
    import torch

    register_config()

    @hydra.main(version_base=None, config_path=None, config_name="evaluate")
    def _app(cfg):
        if cfg.get("num_threads") is not None:  # once, at start-up: the protocol leaves process state alone
            torch.set_num_threads(int(cfg.num_threads))
        with user_errors("nav.evaluate"):  # a bad checkpoint / scenario / setting: one line, exit 2
            run(cfg)

    _app()


if __name__ == "__main__":
    pop_debug_flag()
    main()
