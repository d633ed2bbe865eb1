"""A plain ``pip install .`` (a wheel, not the editable checkout) runs from any directory: configs/ and mjcf/ ship
inside the package (nav/resources.py), so nothing is looked up relative to the source tree."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    """pyproject lists the packages explicitly (it maps nav._data.* onto configs/ and mjcf/); a new subpackage
    left out of that list would be missing from the wheel."""
    import tomllib

    from setuptools import find_packages

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = set(find_packages(str(ROOT), include=["nav", "nav.*"]))
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(ROOT), "-w", str(tmp / "dist")],
                   check=True, capture_output=True, timeout=300)
    wheel = next((tmp / "dist").glob("nav-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(tmp / "site"), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    return tmp


def _run(installed, *args):
    cwd = installed / "elsewhere"
    cwd.mkdir(exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(installed / "site"), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_wheel_runs_train_and_evaluate_from_any_directory(installed):
    out = _run(installed, "-c", "import nav, nav.resources as r; print(nav.__file__); print(r.config_dir()); "
                                "print(r.mjcf_dir())")
    assert out.returncode == 0, out.stderr
    for line in out.stdout.split():
        assert line.startswith(str(installed / "site")), f"{line} is not the installed copy"
    cfg = _run(installed, "-m", "nav.train", "agent=pddrl_p", "scenario=s3", "--cfg", "job")
    assert cfg.returncode == 0, cfg.stderr
    assert "name: pddrl_p" in cfg.stdout and "total_frames: 200000" in cfg.stdout
    ev = _run(installed, "-m", "nav.evaluate", "agent=bba", "scenario=s1", "eval.trials_per_target=1",
              f"out_dir={installed / 'eval'}", "eval.record=false")
    assert ev.returncode == 0, ev.stderr[-2000:]
    summary = json.loads((installed / "eval" / "summary.json").read_text())
    assert summary["trials"] == 4 and summary["scenario_path"].startswith(str(installed / "site"))
