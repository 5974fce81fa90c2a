"""The live agent's configuration, one typed object (light to import: the CLI builds its flags from it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from skytrack.agent.policies import policy_entry
from skytrack.ground.zenoh_io import ZenohConfig


@dataclass
class AgentConfig:
    """Everything the live agent needs; `skytrack agent` offers these fields as flags and SKYTRACK_AGENT_*
    environment variables."""

    mavlink: str = "udpin:127.0.0.1:14030"
    """autopilot link: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device,baud (PX4 SITL's
    onboard-payload link, 14280 -> 14030)"""
    signing_key: Path | None = None
    """MAVLink 2 signing key file (64 hex characters), the SITL's or the autopilot's: the agent signs what it
    sends and acts only on signed messages"""
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    vehicle: str = "vehicle1"
    """<vehicle> in the Zenoh keys"""
    component_id: int = 100
    """MAVLink component id (MAV_COMP_ID_CAMERA): camera-tracking commands are addressed to a camera"""
    tracker: str | None = None
    """tracking unit, any name of agent.trackers.TRACKERS (none: the policy's own, dqn-ground, the flight's
    default, agent.policies.FLIGHT_DEFAULT_TRACKER; for the dqn policy, cf-dqn-norefine, which its weights
    were trained through)"""
    policy: str = "pid"
    """flight policy, a live one of agent.policies.POLICIES (pid, dqn)"""
    altitude_m: float = 25.0
    """altitude the pid policy holds, m (the dqn holds the 25 m it was trained at)"""
    setpoints_before_offboard: int = 5
    """velocity setpoints streamed before asking for OFFBOARD, as PX4 requires"""
    status_file: Path | None = None
    """write the agent's status (JSON) here once a second, for container healthchecks"""
    detector: str = "sim"
    """target detector: sim (the project's, trained on simulator frames), none, or a path to your ONNX
    detector (YOLOv8 export layout, COCO classes)"""
    auto_acquire: str | None = None
    """car or pedestrian: once the vehicle hovers (Hold), track the nearest one to the image centre without a
    command"""

    def __post_init__(self) -> None:
        if self.auto_acquire not in (None, "car", "pedestrian"):
            raise ValueError(f"auto_acquire {self.auto_acquire!r}: car or pedestrian")
        if self.tracker is None:
            self.tracker = policy_entry(self.policy).tracker
