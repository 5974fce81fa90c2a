"""The parameter micro-service: PARAM_REQUEST_LIST (streamed PARAM_BURST a service call), _READ, _SET,
values encoded bytewise as PX4 does."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from skytrack.service.autopilot import Autopilot, Severity
from skytrack.service.params import ParamError, ParamType, decode_bytewise, encode_bytewise

PARAM_BURST = 25  # PARAM_VALUEs per service call while streaming the list


def param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()


class ParamProtocol:
    """Mixed into MavlinkEndpoint, which provides `mav` and `send`."""

    autopilot: Autopilot
    mav: mavlink.MAVLink

    def _init_params(self) -> None:
        self._param_queue: list[int] = []

    def _send_param_burst(self) -> None:
        """The next PARAM_BURST values of a list being streamed."""
        for _ in range(min(PARAM_BURST, len(self._param_queue))):
            self._send_param(self._param_queue.pop(0))

    def _send_param(self, index: int) -> None:
        params = self.autopilot.params
        name = params.names[index]
        spec = params.spec(name)
        self.send(
            self.mav.param_value_encode(
                name.encode(),
                encode_bytewise(params[name], spec.type),
                int(spec.type),
                len(params.names),
                index,
            )
        )

    def _on_param_request_list(self, msg: mavlink.MAVLink_message) -> None:
        self._param_queue = list(range(len(self.autopilot.params.names)))

    def _on_param_request_read(self, msg: mavlink.MAVLink_message) -> None:
        names = self.autopilot.params.names
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(msg.param_index)
            return
        name = param_name(msg.param_id)
        if name in names:
            self._send_param(names.index(name))
        else:
            self.autopilot.say(Severity.ERROR, f"[pm] unknown param: {name}")

    def _on_param_set(self, msg: mavlink.MAVLink_message) -> None:
        params = self.autopilot.params
        name = param_name(msg.param_id)
        if name not in params.names:
            self.autopilot.say(Severity.ERROR, f"[pm] unknown param: {name}")
            return
        spec = params.spec(name)
        index = params.names.index(name)
        if msg.param_type != spec.type:
            self.autopilot.say(
                Severity.ERROR, f"[pm] {name}: type {msg.param_type}, expected {int(spec.type)}"
            )
            self._send_param(index)  # the unchanged value tells the client it was refused
            return
        try:
            params.set(name, decode_bytewise(msg.param_value, ParamType(spec.type)))
        except ParamError as exc:
            self.autopilot.say(Severity.ERROR, f"[pm] {exc}")
        else:
            self.autopilot.params_changed()
        self._send_param(index)
