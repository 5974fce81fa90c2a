"""The camera on Zenoh: raw frames with a header, a JPEG twin, camera info and ground truth.

Publishers drop rather than block (CongestionControl.DROP), so a slow or
vanished subscriber never stalls the simulation and no queue grows without
bound; the JPEG twin is only encoded while someone subscribes to it.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict

import cv2
import numpy as np

from skytrack.ground import wire
from skytrack.ground.zenoh_io import ZenohConfig, open_session
from skytrack.sim.camera import CameraPose, Intrinsics, TargetTruth


class FramePublisher:
    def __init__(
        self,
        config: ZenohConfig,
        intrinsics: Intrinsics,
        rate_hz: float,
        vehicle: str = "vehicle1",
        camera: str = "cam0",
        jpeg_quality: int = 80,
    ) -> None:
        import zenoh

        try:
            self.session = open_session(config)
        except Exception as exc:  # zenoh.ZError: an endpoint in use, a bad locator
            raise RuntimeError(
                f"cannot open Zenoh (listen {config.listen}, connect {config.connect}): {exc}"
            ) from None
        drop = zenoh.CongestionControl.DROP
        self._source_info = zenoh.SourceInfo
        self.k = intrinsics
        self.rate_hz = rate_hz
        self.jpeg_quality = jpeg_quality
        self._image = self.session.declare_publisher(
            wire.image_key(vehicle, camera), congestion_control=drop, express=True
        )
        self._jpeg = self.session.declare_publisher(
            wire.jpeg_key(vehicle, camera), congestion_control=drop, express=True
        )
        self._info = self.session.declare_publisher(wire.info_key(vehicle, camera), congestion_control=drop)
        self._truth = self.session.declare_publisher(
            wire.truth_key(vehicle), congestion_control=drop, express=True
        )
        self._info_payload = wire.CameraInfo(
            intrinsics.width,
            intrinsics.height,
            intrinsics.fx,
            intrinsics.fy,
            intrinsics.cx,
            intrinsics.cy,
            rate_hz,
        ).to_json()
        self._last_info = 0.0
        self.seq = 0

    def publish(
        self, time_us: int, image: np.ndarray, pose: CameraPose | None, truths: list[TargetTruth] | None
    ) -> None:
        """One frame. A real camera has no truth, and no pose unless a gimbal reports one (None:
        unknown, NaN)."""
        k = self.k
        if pose is None:
            nan = float("nan")
            position, quaternion, pitch, yaw = (nan, nan, nan), (nan, nan, nan, nan), nan, nan
        else:
            position, quaternion, pitch, yaw = (
                tuple(float(v) for v in pose.position),
                pose.quaternion,
                pose.pitch,
                pose.yaw,
            )
        header = wire.FrameHeader(
            self.seq,
            time_us,
            time.time_ns(),
            k.width,
            k.height,
            wire.Encoding.BGR8,
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            position,
            quaternion,
            pitch,
            yaw,
        ).pack()
        # the source (this publisher, this frame's number) lets a subscriber lock onto one camera
        self._image.put(
            image.tobytes(), attachment=header, source_info=self._source_info(self._image.id, self.seq)
        )
        if self._jpeg.matching_status.matching:
            ok, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if ok:
                self._jpeg.put(jpg.tobytes(), attachment=header)
        if truths is not None:
            self._truth.put(
                json.dumps({"seq": self.seq, "time_us": time_us, "targets": [asdict(t) for t in truths]})
            )
        now = time.monotonic()
        if now - self._last_info > 1.0:
            self._last_info = now
            self._info.put(self._info_payload)
        self.seq += 1

    def close(self) -> None:
        for p in (self._image, self._jpeg, self._info, self._truth):
            p.undeclare()
        self.session.close()
