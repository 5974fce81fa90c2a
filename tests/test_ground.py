"""The camera's view of the ground (agent.ground_plane) and the target's track on it (agent.ground_track)."""

import math

import numpy as np
import pytest

from skytrack.agent import detector_check as dc
from skytrack.agent import ground_track
from skytrack.agent.detector import Detection
from skytrack.agent.ground_plane import CameraView, rotation_of
from skytrack.agent.ground_track import GroundTrack
from skytrack.ground.wire import Encoding, FrameHeader
from skytrack.sim.camera import CameraPose, Intrinsics, camera_rotation
from skytrack.sim.scenario import CameraConfig

K = Intrinsics.from_config(CameraConfig())


def _view(north=0.0, east=0.0, altitude=30.0, pitch=-60.0, yaw=30.0) -> CameraView:
    rotation = camera_rotation(math.radians(pitch), math.radians(yaw))
    return CameraView.of(K.fx, K.fy, K.cx, K.cy, np.array([north, east, -altitude]), rotation)


def test_a_ground_point_and_its_pixel_map_to_each_other():
    view = _view()
    for ground in ([20.0, 5.0], [12.0, 14.0], [30.0, -3.0]):
        pixel = view.to_pixel(ground)
        assert pixel is not None
        assert view.to_ground(pixel) == pytest.approx(ground, abs=1e-6)


def test_the_frame_centre_is_where_the_optical_axis_meets_the_ground():
    view = _view(altitude=30.0, pitch=-60.0, yaw=90.0)  # looking east, 60 degrees down
    north, east = view.to_ground((K.cx, K.cy))
    assert north == pytest.approx(0.0, abs=1e-9)
    assert east == pytest.approx(30.0 / math.tan(math.radians(60.0)))


def test_a_pixel_above_the_horizon_has_no_ground_point_and_a_point_behind_the_camera_no_pixel():
    view = _view(pitch=-5.0, yaw=0.0)
    assert view.to_ground((K.cx, 0.0)) is None  # (the top row looks above the horizon)
    assert view.to_pixel([-50.0, 0.0]) is None


def test_a_header_s_quaternion_gives_the_camera_s_rotation():
    rotation = camera_rotation(math.radians(-45.0), math.radians(-120.0))
    pose = CameraPose(np.array([3.0, -4.0, -25.0]), rotation, math.radians(-45.0), math.radians(-120.0))
    assert rotation_of(pose.quaternion) == pytest.approx(rotation, abs=1e-9)
    header = FrameHeader(
        1, 0, 0, K.width, K.height, Encoding.BGR8, K.fx, K.fy, K.cx, K.cy,
        tuple(pose.position), pose.quaternion, pose.pitch, pose.yaw,
    )  # fmt: skip
    view = CameraView.from_header(FrameHeader.unpack(header.pack()))  # (through the wire's float32s)
    assert view.to_ground((100.0, 300.0)) == pytest.approx(_of(pose).to_ground((100.0, 300.0)), abs=1e-3)


def _of(pose: CameraPose) -> CameraView:
    return CameraView.of(K.fx, K.fy, K.cx, K.cy, pose.position, pose.rotation)


@pytest.mark.parametrize(
    "position, attitude",
    [
        ((math.nan, math.nan, math.nan), (1.0, 0.0, 0.0, 0.0)),  # a real camera without a pose
        ((0.0, 0.0, -20.0), (0.0, 0.0, 0.0, 0.0)),  # no rotation
        ((0.0, 0.0, 2.0), (1.0, 0.0, 0.0, 0.0)),  # below the ground
        ((0.0, 0.0, -20.0), (math.inf, 0.0, 0.0, 0.0)),
    ],
)
def test_a_header_without_a_usable_pose_gives_no_view(position, attitude):
    header = FrameHeader(
        1, 0, 0, 640, 480, Encoding.BGR8, 500.0, 500.0, 320.0, 240.0, position, attitude, 0, 0
    )
    assert CameraView.from_header(header) is None


def test_the_followed_detection_heads_on_over_the_ground_while_the_camera_moves():
    """Followed on the ground, a car driving north at 0.1 m a frame is looked for where it drives, though
    the camera flew east and then stopped: in pixels the car seemed to move west too, with the camera."""
    views = [_view(east=0.5 * min(f, 20), yaw=0.0) for f in range(0, 31, 10)]
    car = [np.array([20.0 + 0.1 * f, 0.0]) for f in range(0, 31, 10)]

    def seen(f):
        u, v = views[f // 10].to_pixel(car[f // 10])
        return Detection((u - 10, v - 10, 20, 20), "car", 0.5)

    on_ground = dc.Followed(seen(0), 0, views[0])
    in_pixels = dc.Followed(seen(0), 0)
    for f in (10, 20):
        on_ground.see(seen(f), f, views[f // 10])
        in_pixels.see(seen(f), f)
    truth = views[3].to_pixel(car[3])
    assert np.linalg.norm(on_ground.heading(30, views[3]) - truth) < 0.5
    assert np.linalg.norm(in_pixels.heading(30) - truth) > 5.0  # (the camera's motion, taken for the car's)
    assert np.linalg.norm(on_ground.heading(30) - truth) > 5.0  # (no view: it extrapolates in pixels)


def _track(speed_mps: float, looks: int = 4, every: int = 5) -> GroundTrack:
    """A track confirmed every `every` frames on a car driving north at `speed_mps`."""
    track = GroundTrack()
    for i in range(looks):
        f = i * every
        track.confirm(np.array([speed_mps * f / ground_track.FRAME_RATE_HZ, 0.0]), f)
    return track


def test_a_box_left_behind_by_a_fast_car_is_sent_where_the_car_was_heading():
    track = _track(10.0)  # (last confirmed at frame 15, 5 m north)
    ahead = track.left_behind(np.array([5.2, 0.0]), 25)  # the box has stopped; a third of a second later
    assert ahead == pytest.approx([5.0 + 10.0 * 10 / 30, 0.0])


def test_a_box_that_keeps_up_with_the_car_or_a_car_that_brakes_as_a_car_can_is_not_moved():
    track = _track(10.0)
    assert track.left_behind(np.array([5.0 + 3.2, 0.1]), 25) is None  # (kept up)
    # 1 g for a third of a second leaves 2.8 m of the 3.3: within the margin
    assert track.left_behind(np.array([5.0 + 10 / 3 - 9.8 / 18, 0.0]), 25) is None


def test_a_slow_target_a_box_long_unconfirmed_or_one_off_the_ground_is_not_coasted():
    assert _track(2.0).left_behind(np.array([0.4, 0.0]), 60) is None  # (walking pace)
    track = _track(10.0)
    assert track.left_behind(np.array([5.0, 0.0]), 15 + int(4 * ground_track.FRAME_RATE_HZ)) is None
    assert track.left_behind(None, 25) is None
    track.confirm(None, 20)  # (the box's point above the horizon: the track starts again)
    assert track.left_behind(np.array([5.0, 0.0]), 25) is None


def test_a_detection_is_taken_for_the_target_only_where_it_could_have_driven():
    track = _track(10.0)  # (5 m north at frame 15, driving north at 10 m/s)
    second = int(ground_track.FRAME_RATE_HZ)
    assert track.could_reach(np.array([15.0, 0.0]), 15 + second)  # (where it was heading)
    assert _track(4.0).could_reach(np.array([2.0 + 1.0, 3.5]), 15 + second)  # (turned off at a junction)
    assert not track.could_reach(np.array([5.0 + 25.0, 0.0]), 15 + second)  # (too far for a second)
    assert not track.could_reach(np.array([5.0, -20.0]), 15 + second)  # (a car parked further off)
    assert GroundTrack().could_reach(np.array([100.0, 0.0]), 10)  # (no track yet: anywhere)
    assert track.could_reach(None, 20)


def test_a_detection_behind_where_a_fast_target_could_have_braked_to_is_not_taken_for_it():
    track = _track(10.0)  # (5 m north at frame 15)
    assert not track.could_reach(np.array([5.0 - 4.0, 1.0]), 23)  # (a parked car just behind it)
    assert track.could_reach(np.array([5.0 + 2.5, 0.0]), 23)  # (where it drove)
    assert _track(2.0).could_reach(np.array([0.5 - 1.0, 0.0]), 23)  # (a walking pace: it may turn back)
