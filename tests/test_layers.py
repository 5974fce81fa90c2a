"""The layers of DESIGN.md hold: import-linter's contracts (pyproject.toml) over the installed namespace."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def stage_namespace(dest: Path) -> Path:
    """The `skytrack` package as the wheel lays it out, from pyproject's package-dir mapping.

    import-linter walks a package's folder on disk; the top-level folders (sim/, agent/, ...) only
    become `skytrack.sim`, `skytrack.agent` through the mapping, so the tree is assembled first.
    """
    mapping = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    for package, folder in sorted(mapping.items()):
        target = dest.joinpath(*package.split("."))
        shutil.copytree(
            REPO / folder,
            target,
            dirs_exist_ok=True,
            ignore=shutil.ignore_patterns("__pycache__", "weights", "*.toml"),
        )
    return dest


def test_import_contracts_hold(tmp_path):
    stage = stage_namespace(tmp_path / "site")
    lint = Path(sys.executable).with_name("lint-imports")
    env = {**os.environ, "PYTHONPATH": str(stage)}
    out = subprocess.run(
        [str(lint), "--config", str(REPO / "pyproject.toml"), "--no-cache"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout, out.stdout


def test_wheel_has_one_top_level_package():
    mapping = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert {p.split(".")[0] for p in mapping["packages"]} == {"skytrack"}
    assert {p.split(".")[0] for p in mapping["package-dir"]} == {"skytrack"}
