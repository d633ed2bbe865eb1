"""``python -m nav.evaluate``: the evaluation protocol on a checkpoint or the BBA; the code is ``nav.evaluation.cli``."""

from nav.evaluation.cli import main, register_config

if __name__ == "__main__":
    import sys

    from nav.cli import check_hydra_overrides, pop_debug_flag

    pop_debug_flag()
    register_config()
    check_hydra_overrides("nav.evaluate", "evaluate", stored=True)
    sys.exit(main())
