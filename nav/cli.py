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
def user_errors(prog: str):
    """Turn a user error raised inside the block into ``prog: error: <message>`` and exit code 2."""
    try:
        yield
    except user_error_types() as e:
        if debug_enabled():
            raise
        print(f"{prog}: error: {e}", file=sys.stderr)
        print(f"{prog}: (add --debug for the traceback)", file=sys.stderr)
        sys.exit(USER_ERROR_EXIT)
