"""The `skytrack` command: documented flags, configuration refused at start with the reason."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

from skytrack.cli import app
from skytrack.service.config import SitlConfig

runner = CliRunner()


def test_sitl_help_documents_flags():
    result = runner.invoke(app, ["sitl", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    for flag in (
        "--speed",
        "--seed",
        "--wind-north",
        "--gust",
        "--gcs-port",
        "--api-port",
        "--tcp-port",
        "--config",
    ):
        assert flag in result.output


def test_bad_configuration_fails_at_start_with_field_and_reason(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("speed = -3\n")
    out = subprocess.run(
        [sys.executable, "-m", "skytrack", "sitl", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "speed" in out.stderr and "greater than 0" in out.stderr
    out = subprocess.run(
        [sys.executable, "-m", "skytrack", "sitl", "--physics-rate", "300"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "physics_rate_hz" in out.stderr
    out = subprocess.run(
        [sys.executable, "-m", "skytrack", "sitl", "--config", str(tmp_path / "missing.toml")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "does not exist" in out.stderr


def test_config_precedence_toml_env_flags(tmp_path, monkeypatch):
    toml = tmp_path / "sitl.toml"
    toml.write_text("seed = 3\nspeed = 2.0\n[vehicle.wind]\nnorth_mps = 1.5\n")
    cfg = SitlConfig.load(toml)
    assert (cfg.seed, cfg.speed, cfg.vehicle.wind.north_mps) == (3, 2.0, 1.5)
    monkeypatch.setenv("SKYTRACK_SEED", "4")
    monkeypatch.setenv("SKYTRACK_VEHICLE__WIND__EAST_MPS", "2.5")
    cfg = SitlConfig.load(toml)
    assert (cfg.seed, cfg.vehicle.wind.east_mps, cfg.vehicle.wind.north_mps) == (4, 2.5, 1.5)
    cfg = SitlConfig.load(toml, seed=9, vehicle__wind__north_mps=0.5)
    assert (cfg.seed, cfg.vehicle.wind.north_mps, cfg.vehicle.wind.east_mps) == (9, 0.5, 2.5)


def test_bench_prints_a_realtime_factor():
    result = runner.invoke(app, ["bench", "lockstep", "--seconds", "2", "--repeats", "1"])
    assert result.exit_code == 0
    assert "x real time" in result.output


def test_a_command_that_needs_the_training_extra_says_so(monkeypatch, capsys):
    import pytest

    import skytrack.cli as cli

    def needs_gymnasium():
        raise ModuleNotFoundError("No module named 'gymnasium'", name="gymnasium")

    monkeypatch.setattr(cli, "app", needs_gymnasium)
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    assert exit_.value.code == 2
    assert "pip install 'skytrack[train]'" in capsys.readouterr().err
