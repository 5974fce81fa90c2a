"""Opening a Zenoh session the way zenoh-python's examples do (--mode, --connect, --listen).

Shared by the SITL's camera publisher, the viewer and the agent, so all of
them take the same flags and `SKYTRACK_ZENOH__*` variables.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, field_validator

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # the SITL listens here; viewers, probes and agents connect here


class ZenohConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    mode: str = Field("peer", description="Zenoh mode: peer, client or router.")
    connect: list[str] = Field(
        default_factory=list, description="Endpoints to connect to, e.g. tcp/127.0.0.1:7447."
    )
    listen: list[str] = Field(
        default_factory=list, description="Endpoints to listen on, e.g. tcp/0.0.0.0:7447."
    )
    multicast_scouting: bool = Field(
        False,
        description="Find peers by UDP multicast on the local network. Off by default: processes on one "
        "host meet at the SITL's endpoint (DEFAULT_ENDPOINT), and nothing is sent off the machine.",
    )

    config_file: Path | None = Field(
        None,
        description="A Zenoh configuration file (JSON5) under these settings: Zenoh's own TLS, "
        "authentication and access control (see docs/architecture.md); the fields above win.",
    )

    @field_validator("config_file")
    @classmethod
    def _readable(cls, v: Path | None) -> Path | None:
        if v is not None and not Path(v).is_file():
            raise ValueError(f"Zenoh configuration file {v} does not exist")
        return v

    @field_validator("mode")
    @classmethod
    def _mode(cls, v: str) -> str:
        if v not in ("peer", "client", "router"):
            raise ValueError(f"mode {v!r} must be peer, client or router")
        return v

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            proto, _, addr = e.partition("/")
            if proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream") or not addr:
                raise ValueError(f"endpoint {e!r} must look like tcp/HOST:PORT")
        return v

    def to_zenoh(self):
        import zenoh

        try:
            conf = zenoh.Config.from_file(str(self.config_file)) if self.config_file else zenoh.Config()
        except Exception as exc:  # zenoh.ZError: not JSON5, an unknown key
            raise ValueError(f"Zenoh configuration file {self.config_file}: {exc}") from None
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        return conf


def open_session(config: ZenohConfig):
    import zenoh

    return zenoh.open(config.to_zenoh())
