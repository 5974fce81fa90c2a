"""`eval compare`: two closed-loop reports paired run by run (skytrack.training.closed_loop_compare)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from skytrack.cli import app
from skytrack.training.closed_loop_compare import ReportError, compare, load_report


def _report(in_view: dict[str, float], centre: float = 0.2, crashes: int = 0, policy: str = "pid") -> dict:
    runs = {
        k: {"in_view_fraction": v, "mean_center_error": centre, "crashes": crashes, "geofence_breaches": 0}
        for k, v in in_view.items()
    }
    return {"policy": policy, "tracker": "dqn-quick", "duration_s": 60.0, "approach": "behind", "runs": runs}


def test_runs_are_paired_by_scenario_and_seed_with_the_standard_error_of_the_mean_difference():
    rng = np.random.default_rng(3)
    keys = [f"{s}/seed{i}" for s in ("car-turns", "look-alikes") for i in range(8)]
    a = dict(zip(keys, rng.uniform(0.5, 1.0, len(keys))))
    b = {k: min(1.0, v + rng.normal(0.01, 0.05)) for k, v in a.items()}
    b["look-alikes/seed3"] = 0.2  # a run lost for good
    b["car-follow/seed0"] = 1.0  # flown only after: not compared
    result = compare(_report(a), _report(b, centre=0.1, crashes=1, policy="dqn-residual"))
    diff = np.array([100 * (b[k] - a[k]) for k in keys])
    o = result["overall"]
    assert o["runs"] == 16 and result["only_after"] == ["car-follow/seed0"] and result["only_before"] == []
    assert o["paired_mean"] == pytest.approx(diff.mean())
    assert o["standard_error"] == pytest.approx(diff.std(ddof=1) / math.sqrt(16))
    assert o["in_view_after"] - o["in_view_before"] == pytest.approx(diff.mean())
    assert o["worse_by_big"] == int((diff < -10).sum()) >= 1
    assert o["centre_error_before"] == pytest.approx(0.2) and o["centre_error_after"] == pytest.approx(0.1)
    assert o["centre_error_lower_in"] == 16 and (o["crashes_before"], o["crashes_after"]) == (0, 16)
    looks = result["per_scenario"]["look-alikes"]
    assert looks["runs"] == 8 and any(c["run"] == "look-alikes/seed3" for c in looks["changed"])
    assert all(abs(c["after"] - c["before"]) > 1.0 for c in o["changed"])
    assert result["after"]["policy"] == "dqn-residual"


def test_the_command_prints_the_paired_figures_and_writes_them(tmp_path):
    before, after, out = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "cmp" / "c.json"
    before.write_text(json.dumps(_report({"car-turns/seed0": 0.5, "car-turns/seed1": 1.0})))
    after.write_text(json.dumps(_report({"car-turns/seed0": 0.9, "car-turns/seed1": 1.0})))
    r = CliRunner().invoke(app, ["eval", "compare", str(before), str(after), "--json", str(out)])
    assert r.exit_code == 0, r.output
    assert "paired +20.00 points (standard error 20.00) over 2 runs" in r.output
    assert json.loads(out.read_text())["overall"]["changed"] == [
        {"run": "car-turns/seed0", "before": 50.0, "after": 90.0}
    ]


@pytest.mark.parametrize(
    "text, why",
    [
        ("{not json", "not a readable JSON file"),
        ('{"runs": {"a/seed0": {}}}', "not a closed-loop report"),
        ("[1, 2]", "not a closed-loop report"),
        (
            '{"runs": {"a/seed0": {"in_view_fraction": NaN}}}',
            "a/seed0: in_view_fraction nan is not within 0..1",
        ),
        ('{"runs": {"a/seed0": {"in_view_fraction": 3.0}}}', "in_view_fraction 3.0 is not within 0..1"),
    ],
)
def test_a_file_that_is_not_a_closed_loop_report_is_refused_by_name(tmp_path, text, why):
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    with pytest.raises(ReportError, match=why):
        load_report(bad)
    good = tmp_path / "good.json"
    good.write_text(json.dumps(_report({"car-turns/seed0": 1.0})))
    r = CliRunner().invoke(app, ["eval", "compare", str(good), str(bad)], env={"COLUMNS": "300"})
    assert r.exit_code == 2 and "bad.json" in r.output and why in r.output


def test_reports_that_share_no_run_are_refused():
    with pytest.raises(ReportError, match="share no run"):
        compare(_report({"car-turns/seed0": 1.0}), _report({"car-turns/seed1": 1.0}))
