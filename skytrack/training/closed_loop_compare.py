"""Two closed-loop reports (`eval closed-loop --json`) compared run by run: which change was a gain.

A closed-loop run is chaotic (docs/flight-agent.md, "One run is one draw"): a change re-rolls some runs
both ways, so two means alone do not say whether it helped. Paired by run (the same scenario and seed
flown by both), the mean difference and its standard error do: a gain of a standard error or more is one
the runs can tell from a re-roll. Also per scenario, the runs that changed, the centre error and crashes.
Figures are in points of "in view" (percent of the run's time).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


class ReportError(ValueError):
    """A file that is not a closed-loop report, or two that share no run."""


def load_report(path: Path) -> dict:
    """The closed-loop report at `path`; a ReportError naming the file if it is not one."""
    try:
        report = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: not a readable JSON file ({exc})") from None
    runs = report.get("runs") if isinstance(report, dict) else None
    if not isinstance(runs, dict) or not all(
        isinstance(m, dict) and isinstance(m.get("in_view_fraction"), (int, float)) for m in runs.values()
    ):
        raise ReportError(f"{path}: not a closed-loop report (no runs with in_view_fraction)")
    for run, m in runs.items():
        if not 0.0 <= m["in_view_fraction"] <= 1.0:  # (NaN too)
            raise ReportError(f"{path}: {run}: in_view_fraction {m['in_view_fraction']} is not within 0..1")
    return report


def _order(run: str) -> tuple:
    """A run's place: by scenario, then by seed as a number ("car-turns/seed12" after ".../seed2")."""
    scenario, _, seed = run.partition("/seed")
    return (scenario, int(seed) if seed.isdigit() else math.inf, seed)


def _centre(runs: dict, keys: list[str]) -> float | None:
    values = [runs[k].get("mean_center_error") for k in keys]
    values = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return float(np.mean(values)) if values else None


def _paired(a: dict, b: dict, keys: list[str], changed: float, big: float) -> dict:
    before = np.array([100 * a[k]["in_view_fraction"] for k in keys])
    after = np.array([100 * b[k]["in_view_fraction"] for k in keys])
    diff = after - before
    se = float(diff.std(ddof=1) / math.sqrt(len(diff))) if len(diff) > 1 else None
    return {
        "better_by_big": int((diff > big).sum()),
        "worse_by_big": int((diff < -big).sum()),
        "runs": len(keys),
        "in_view_before": float(before.mean()),
        "in_view_after": float(after.mean()),
        "paired_mean": float(diff.mean()),
        "standard_error": se,
        "changed": [
            {"run": k, "before": float(x), "after": float(y)}
            for k, x, y in zip(keys, before, after)
            if abs(y - x) > changed
        ],
    }


def compare(a: dict, b: dict, changed: float = 1.0, big: float = 10.0) -> dict:
    """Report `b` against `a` over the runs both flew: overall and per scenario, the mean in view of each,
    the paired mean difference (b - a, points) and its standard error, the runs changed by more than
    `changed` points, how many by more than `big` either way, centre errors and crashes."""
    ra, rb = a["runs"], b["runs"]
    keys = sorted(set(ra) & set(rb), key=_order)
    if not keys:
        raise ReportError("the two reports share no run (scenario and seed)")
    overall = _paired(ra, rb, keys, changed, big)
    overall.update(
        centre_error_before=_centre(ra, keys),
        centre_error_after=_centre(rb, keys),
        centre_error_lower_in=sum(
            isinstance(rb[k].get("mean_center_error"), (int, float))
            and isinstance(ra[k].get("mean_center_error"), (int, float))
            and rb[k]["mean_center_error"] < ra[k]["mean_center_error"]
            for k in keys
        ),
        crashes_before=sum(ra[k].get("crashes", 0) + ra[k].get("geofence_breaches", 0) for k in keys),
        crashes_after=sum(rb[k].get("crashes", 0) + rb[k].get("geofence_breaches", 0) for k in keys),
    )
    scenarios = {}
    for name in sorted({_order(k)[0] for k in keys}):
        scenarios[name] = _paired(ra, rb, [k for k in keys if _order(k)[0] == name], changed, big)
    return {
        "before": {k: a.get(k) for k in ("policy", "tracker", "duration_s", "approach")},
        "after": {k: b.get(k) for k in ("policy", "tracker", "duration_s", "approach")},
        "only_before": sorted(set(ra) - set(rb)),
        "only_after": sorted(set(rb) - set(ra)),
        "overall": overall,
        "per_scenario": scenarios,
    }
