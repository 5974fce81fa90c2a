"""Container healthchecks: is the SITL's autopilot ready to arm, is the agent receiving frames."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402


def sitl_ready(url: str, timeout_s: float = 3.0, signing_key: Path | None = None) -> tuple[bool, str]:
    """Connect to `url` and read one SYS_STATUS from the autopilot: healthy when its pre-arm check passes.
    With `signing_key` (the SITL's key file) the heartbeat it sends is signed."""
    from skytrack.ground.signing import KeyFileError, load_key, now_timestamp

    try:
        key = load_key(signing_key) if signing_key is not None else None
    except KeyFileError as exc:
        return False, str(exc)
    try:
        conn = mavutil.mavlink_connection(url, source_system=254, source_component=191, dialect="common")
    except OSError as exc:
        return False, f"cannot connect to {url}: {exc}"
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, initial_timestamp=now_timestamp())
    try:
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        msg = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=timeout_s)
    except OSError as exc:
        return False, f"link to {url} failed: {exc}"
    finally:
        conn.close()
    if msg is None:
        return False, f"no SYS_STATUS from {url} within {timeout_s:g} s"
    bit = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
    if msg.onboard_control_sensors_health & bit:
        return True, "ready to arm"
    return False, "pre-arm checks failing"


def agent_receiving(status_file: Path, max_age_s: float = 3.0) -> tuple[bool, str]:
    """Read the agent's status file: healthy when it is fresh and a frame arrived within `max_age_s`."""
    try:
        status = json.loads(status_file.read_text())
    except (OSError, ValueError) as exc:
        return False, f"no readable status in {status_file}: {exc}"
    age = time.time() - float(status.get("written", 0.0))
    if age > max_age_s:
        return False, f"status is {age:.1f} s old: the agent is not running its loop"
    frame_age = status.get("last_frame_age_s")
    if frame_age is None or frame_age > max_age_s:
        return False, "no camera frames" if frame_age is None else f"last frame {frame_age:.1f} s ago"
    return True, f"receiving frames ({status.get('frames', 0)} so far), state {status.get('state')}"
