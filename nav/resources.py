"""Where the package's data lives: the Hydra configs (``configs/``) and the MJCF scenes (``mjcf/``).

Both folders sit at the top of the repository (the project layout), and a wheel ships them inside the package
as ``nav/_data/configs`` and ``nav/_data/mjcf`` (``pyproject.toml``: ``[tool.setuptools.package-dir]`` maps
those package paths onto the top-level folders). This module is the one place that knows both layouts, so
``python -m nav.train`` works from any directory after ``pip install .`` as well as from an editable checkout.
"""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent
#: a file each data folder must hold: it tells a real data folder from an unrelated folder of the same name
_MARKERS = {"configs": "train.yaml", "mjcf": "robot.xml"}


def data_dir(name: str) -> Path:
    """The ``configs`` or ``mjcf`` folder: the source tree's (checkout, editable install) or the wheel's."""
    if name not in _MARKERS:
        raise ValueError(f"unknown data folder {name!r}: expected one of {', '.join(_MARKERS)}")
    for candidate in (_PKG.parent / name, _PKG / "_data" / name):
        if (candidate / _MARKERS[name]).is_file():
            return candidate
    raise FileNotFoundError(
        f"nav's {name}/ folder is missing: looked in {_PKG.parent / name} and {_PKG / '_data' / name}; "
        "reinstall the package (pip install .)"
    )


def config_dir() -> Path:
    return data_dir("configs")


def mjcf_dir() -> Path:
    return data_dir("mjcf")
