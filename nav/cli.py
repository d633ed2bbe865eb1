"""How the command-line tools (``nav.train``, ``nav.evaluate``, ``nav.report``, ...) end on a user's mistake.

A bad setting, scenario file or checkpoint is the user's to fix, so it gets one clear line on stderr and exit
code 2, not a Python traceback under Hydra's "HYDRA_FULL_ERROR" hint. ``--debug`` on the command line (or
``HYDRA_FULL_ERROR=1`` / ``NAV_DEBUG=1`` in the environment) shows the traceback instead. Errors that are
the program's fault keep their traceback.
"""

from __future__ import annotations

import contextlib
import os
import sys

#: exit code of a user error (as argparse uses for bad arguments)
USER_ERROR_EXIT = 2


class UserError(ValueError):
    """An error the user caused and can fix (bad config, scenario or checkpoint); its message says how."""


def user_error_types() -> tuple[type[BaseException], ...]:
    """ValueError (our validation, CheckpointError), missing files, YAML and OmegaConf errors."""
    import yaml
    from omegaconf.errors import OmegaConfBaseException

    return (ValueError, FileNotFoundError, yaml.YAMLError, OmegaConfBaseException)


def untouched_run_dir(path) -> bool:
    """A run dir that holds nothing but what Hydra writes at start-up (``.hydra/``, the job's log): a run refused
    before it wrote anything. One with metrics or checkpoints is never removed, whatever the error."""
    from pathlib import Path

    p = Path(path)
    return p.is_dir() and all(c.name in (".hydra", "train.log") for c in p.iterdir())


def pop_debug_flag(argv: list[str] | None = None) -> bool:
    """Remove ``--debug`` from ``sys.argv`` (Hydra would reject it) and remember it in ``NAV_DEBUG``."""
    argv = sys.argv if argv is None else argv
    if "--debug" in argv:
        argv.remove("--debug")
        os.environ["NAV_DEBUG"] = "1"
    return debug_enabled()


def debug_enabled() -> bool:
    return os.environ.get("NAV_DEBUG") == "1" or os.environ.get("HYDRA_FULL_ERROR") == "1"


@contextlib.contextmanager
def user_errors(prog: str, cleanup=None):
    """Turn a user error raised inside the block into ``prog: error: <message>`` and exit code 2. ``cleanup``: a
    directory this invocation created (Hydra's run dir), removed on a user error so that a refused run leaves
    nothing behind."""
    try:
        yield
    except user_error_types() as e:
        if cleanup is not None and untouched_run_dir(cleanup):
            import shutil

            shutil.rmtree(cleanup, ignore_errors=True)
        if debug_enabled():
            raise
        print(f"{prog}: error: {e}", file=sys.stderr)
        print(f"{prog}: (add --debug for the traceback)", file=sys.stderr)
        sys.exit(USER_ERROR_EXIT)


def check_hydra_overrides(prog: str, config_name: str, argv: list[str] | None = None, stored: bool = False) -> None:
    """Compose ``config_name`` with the command line's overrides before Hydra runs the job, so that an unknown
    group choice (``agent=nope``), an unknown key (``optim.lrr=1``) or an unparsable override gets one line naming
    it (and, for a choice, the valid ones) and exit code 2, instead of Hydra's 15-line report and exit 1. Multirun
    sweeps (``-m``) and Hydra's own flags are left to Hydra. ``stored``: the primary config is in Hydra's
    ConfigStore (registered by the caller, as nav.evaluate's is), not searched in configs/."""
    from hydra import compose, initialize, initialize_config_dir
    from hydra.errors import ConfigCompositionException, MissingConfigException, OverrideParseException

    from nav.resources import config_dir

    argv = sys.argv[1:] if argv is None else argv
    if debug_enabled() or any(a.startswith("-") for a in argv):  # -m, --cfg, --help, ...: Hydra's business
        return
    overrides = [a for a in argv if not a.startswith("hydra.") and not a.startswith("hydra/")]
    try:
        context = initialize(version_base="1.3", config_path=None) if stored else \
            initialize_config_dir(str(config_dir()), version_base="1.3")
        with context:
            compose(config_name, overrides=overrides)
    except MissingConfigException as e:
        print(f"{prog}: error: {_missing_choice(e, overrides)}", file=sys.stderr)
        sys.exit(USER_ERROR_EXIT)
    except (ConfigCompositionException, OverrideParseException) as e:
        print(f"{prog}: error: {_first_line(e)}", file=sys.stderr)
        sys.exit(USER_ERROR_EXIT)


def _missing_choice(e, overrides) -> str:
    """``agent=nope is not one of ddpg, ddpg_p, ...`` from Hydra's MissingConfigException."""
    from nav.resources import config_dir

    group = None
    for o in overrides:
        key, _, value = o.lstrip("+~").partition("=")
        if (config_dir() / key).is_dir() and value and not (config_dir() / key / f"{value}.yaml").is_file():
            group = (key, value)
            break
    if group is None:
        return _first_line(e)
    choices = sorted(p.stem for p in (config_dir() / group[0]).glob("*.yaml"))
    return f"{group[0]}={group[1]} is not one of {', '.join(choices)}"


def _first_line(e: BaseException) -> str:
    """Hydra's message, on one line: "Could not override 'a.b'" and its cause ("Key 'b' is not in struct")."""
    parts = [str(e).strip().splitlines()[0]] if str(e).strip() else [type(e).__name__]
    cause = e.__cause__
    if cause is not None and str(cause).strip():
        parts.append(str(cause).strip().splitlines()[0])
    return ": ".join(p.rstrip(".") for p in parts)
