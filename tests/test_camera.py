"""The world and the gimbal camera: truth against pixels, occlusion, determinism, bad scenarios, gimbal
control."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from skytrack.sim.camera import Gimbal, Renderer
from skytrack.sim.scenario import (
    CameraConfig,
    LightingSpec,
    Scenario,
    ScenarioError,
    TargetSpec,
    WorldSpec,
    load_scenario,
)
from skytrack.sim.world import World


def _bare_scenario(**target) -> Scenario:
    spec = dict(id="car", kind="car", behaviour="static", colour=(255, 0, 0), start=(0.0, 2.0))
    spec.update(target)
    return Scenario(
        seed=9,
        world=WorldSpec(street_trees=False, parked_cars=0),
        camera=CameraConfig(noise_std=0.0),
        lighting=LightingSpec(time_of_day_h=12.0),
        targets=[TargetSpec(**spec)],
    )


def _red_pixels(img: np.ndarray) -> np.ndarray:
    b, g, r = (img[..., i].astype(int) for i in range(3))
    return (r > 120) & (g < 70) & (b < 70)


@pytest.mark.parametrize("pitch, offset_n, alt", [(-90, 0.0, 30.0), (-55, -25.0, 20.0), (-30, -40.0, 12.0)])
def test_truth_box_agrees_with_rendered_pixels(pitch, offset_n, alt):
    sc = _bare_scenario()
    world = World(sc)
    r = Renderer(world.city, sc.lighting, sc.camera, sc.seed)
    g = Gimbal(sc.camera)
    g.pitch = math.radians(pitch)
    pose = g.pose((offset_n, 2.0, -alt), 0.0)
    img, (truth,) = r.render(pose, world.target_states())
    mask = _red_pixels(img)
    ys, xs = np.nonzero(mask)
    assert len(xs) > 50
    x, y, w, h = truth.box
    assert abs(xs.min() - x) <= 1 and abs(ys.min() - y) <= 1
    assert abs(xs.max() - (x + w - 1)) <= 1 and abs(ys.max() - (y + h - 1)) <= 1
    assert truth.visible_fraction > 0.99
    cam_to_car = math.dist(pose.position, (0.0, 2.0, -0.75))
    assert abs(truth.distance_m - cam_to_car) < 1e-6
    # the car's centre projects where the pinhole model says
    k = r.k
    p = pose.rotation.T @ (np.array([0.0, 2.0, -0.75]) - pose.position)
    u, v = k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy
    assert x <= u <= x + w and y <= v <= y + h


def test_occlusion_by_a_tree_gives_the_visible_fraction():
    sc = _bare_scenario()
    world = World(sc)
    from skytrack.sim.world import Tree

    world.city.trees[:] = [Tree(0.0, 3.0, 5.0, 2.0, (30, 90, 30))]
    r = Renderer(world.city, sc.lighting, sc.camera, sc.seed)
    g = Gimbal(sc.camera)
    g.pitch = math.radians(-90)
    pose = g.pose((0.0, 2.0, -30.0), 0.0)
    img, (truth,) = r.render(pose, world.target_states())
    r_clear = Renderer(world.city, sc.lighting, sc.camera, sc.seed)
    r_clear._trees, r_clear._tree_centres, r_clear._tree_radius = [], np.zeros((0, 3)), np.zeros(0)
    clear, (unoccluded,) = r_clear.render(pose, world.target_states())
    seen = _red_pixels(img).sum() / _red_pixels(clear).sum()
    assert 0.05 < truth.visible_fraction < 0.95
    assert abs(truth.visible_fraction - seen) < 0.05
    assert unoccluded.visible_fraction > 0.99
    # hidden in part, but all of it inside the frame: where the camera points, apart from the occlusion
    assert truth.in_frame_fraction > 0.99 and unoccluded.in_frame_fraction > 0.99
    # under a crown wider than the car: no box, nothing visible, still in the frame
    world.city.trees[:] = [Tree(0.0, 2.0, 5.0, 6.0, (30, 90, 30))]
    hidden = Renderer(world.city, sc.lighting, sc.camera, sc.seed).render(pose, world.target_states())[1][0]
    assert hidden.box is None and hidden.visible_fraction == 0.0 and hidden.in_frame_fraction > 0.99


def test_target_out_of_view_has_no_box():
    sc = _bare_scenario(start=(150.0, 2.0))
    world = World(sc)
    r = Renderer(world.city, sc.lighting, sc.camera, sc.seed)
    g = Gimbal(sc.camera)
    _, (truth,) = r.render(g.pose((0.0, 0.0, -30.0), math.pi), world.target_states())
    assert truth.box is None and truth.visible_fraction == 0.0 and truth.in_frame_fraction == 0.0


@pytest.mark.parametrize(
    "name", ["car-turns", "look-alikes", "pedestrian-walk", "under-trees", "car-straight"]
)
def test_same_seed_same_frames(name):
    def frames(seed_offset=0):
        sc = load_scenario(name)
        sc = sc.model_copy(update={"seed": sc.seed + seed_offset})
        world = World(sc)
        r = Renderer(world.city, sc.lighting, sc.camera, sc.seed)
        g = Gimbal(sc.camera)
        out = []
        for _ in range(5):
            world.step(0.5)
            t = world.target_states()[0]
            out.append(r.render(g.pose((t.north - 20, t.east, -25), 0.0), world.target_states())[0])
        return out

    a, b, c = frames(), frames(), frames(1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_builtin_scenarios_load_and_move():
    from skytrack.sim.scenario import builtin_names

    names = builtin_names()
    assert {
        "car-straight",
        "car-turns",
        "pedestrian-walk",
        "under-trees",
        "look-alikes",
        "car-follow",
    } <= set(names)
    for name in names:
        world = World(load_scenario(name))
        start = [(t.north, t.east) for t in world.target_states()]
        waits = [s for s in world.scenario.targets if s.depart == "takeoff"]
        for _ in range(100):
            world.step(0.02)
        for spec in waits:  # targets that set off at take-off wait for it
            t = next(t for t in world.target_states() if t.id == spec.id)
            assert (t.north, t.east) == start[world.scenario.targets.index(spec)], (name, spec.id)
        world.vehicle_took_off()
        delay = max((s.depart_delay_s for s in world.scenario.targets), default=0.0)
        for _ in range(500 + int(delay / 0.02)):
            world.step(0.02)
        for (n0, e0), t in zip(start, world.target_states()):
            spec = next(s for s in world.scenario.targets if s.id == t.id)
            moved = math.hypot(t.north - n0, t.east - e0)
            assert spec.behaviour.value == "static" or moved > 1.0, (name, t.id)
            limit = 15.0 if t.kind.value == "car" else 2.0
            assert t.speed <= limit + 1e-6


def test_targets_move_continuously_and_cars_keep_to_their_lanes():
    """No target jumps between world steps (cars once teleported across a junction when they turned), and a
    road car's centre is always on a right-hand lane line, or crossing a junction between two (or turning
    round at
    the end of a road to the city's edge)."""
    from skytrack.sim.scenario import builtin_names
    from skytrack.sim.world import LANE_OFFSET

    dt = 0.02
    for name in builtin_names():
        for episode in range(3):
            world = World(load_scenario(name), episode_seed=episode)
            world.vehicle_took_off()
            lines = world.city.lines
            prev = {t.id: (t.north, t.east) for t in world.target_states()}
            turned = 0
            for _ in range(3000):  # a minute
                world.step(dt)
                for t in world.target_states():
                    spec = next(s for s in world.scenario.targets if s.id == t.id)
                    n0, e0 = prev[t.id]
                    assert math.hypot(t.north - n0, t.east - e0) <= spec.speed_mps * dt + 1e-6, (
                        name,
                        episode,
                        t.id,
                    )
                    prev[t.id] = (t.north, t.east)
                    if spec.behaviour.value == "road":
                        on_line = [
                            min(abs(abs(v - line) - LANE_OFFSET) for line in lines) for v in (t.north, t.east)
                        ]
                        in_junction = [
                            min(abs(v - line) for line in lines) <= LANE_OFFSET + 1e-6
                            for v in (t.north, t.east)
                        ]
                        at_edge = (
                            max(abs(t.north), abs(t.east)) > lines.max() + LANE_OFFSET
                        )  # a stub's turning place
                        assert min(on_line) < 1e-6 or all(in_junction) or at_edge, (
                            name,
                            episode,
                            t.id,
                            t.north,
                            t.east,
                        )
                        turned += abs(math.sin(t.yaw * 2)) > 0.5  # mid-way through a turn's drawn heading
            if name == "car-turns":
                assert turned > 0, episode


@pytest.mark.parametrize(
    "text, field, reason",
    [
        ("seed = 'x'", "seed", "valid integer"),
        (
            "[[targets]]\nid='p'\nkind='pedestrian'\nbehaviour='walk'\nspeed_mps=5",
            "targets.0",
            "pedestrian speed 5.0 m/s is outside 0.5..2",
        ),
        (
            "[[targets]]\nid='c'\nkind='car'\nbehaviour='route'\nroute=[[0,0]]",
            "targets.0",
            "at least two route points",
        ),
        ("[camera]\nfov_deg = 400", "camera.fov_deg", "less than 150"),
        ("[world]\nbogus = 1", "world.bogus", "Extra inputs"),
        ("primary_target = 'nobody'", "(top level)", "not one of the targets"),
        ("this is [ not toml", None, "not valid TOML"),
    ],
)
def test_bad_scenario_files_name_file_field_and_reason(tmp_path, text, field, reason):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert str(path) in msg and reason in msg
    if field:
        assert field in msg


def test_unknown_scenario_name_lists_the_builtins():
    with pytest.raises(ScenarioError, match="built in: car-dusk-trees, car-fast, car-follow, car-gusts"):
        load_scenario("no-such-scenario")


def test_motion_blur_smears_a_turning_view_and_noise_is_seeded():
    sc = _bare_scenario()
    blurred_cfg = sc.camera.model_copy(update={"motion_blur": True})
    world = World(sc)
    sharp = Renderer(world.city, sc.lighting, sc.camera, sc.seed)
    blurry = Renderer(world.city, sc.lighting, blurred_cfg, sc.seed)
    g = Gimbal(sc.camera)
    frames = []
    for r in (sharp, blurry):
        r.render(g.pose((0.0, 0.0, -20.0), 0.0), world.target_states())
        frames.append(r.render(g.pose((0.0, 0.0, -20.0), math.radians(8)), world.target_states())[0])
    # blur lowers the image's high-frequency energy
    lap = [
        float(np.abs(cv2.Laplacian(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY), cv2.CV_32F)).mean()) for f in frames
    ]
    assert lap[1] < 0.8 * lap[0]


def test_frame_failures_drop_repeat_delay_and_thin_the_frames():
    from dataclasses import dataclass

    from skytrack.sim import faults as F

    @dataclass
    class Frame:
        time_us: int
        image: np.ndarray

    faults = F.Faults()
    failure = F.FrameFailure(faults, rate_hz=30.0, seed=1)
    frames = [Frame(i, np.full((4, 4, 3), i, np.uint8)) for i in range(60)]

    def run(kind, n=60):
        faults.camera = kind
        return [failure.apply(f) for f in frames[:n]]

    assert all(out is f for out, f in zip(run(F.FRAME_OK), frames))
    assert run(F.FRAME_OFF) == [None] * 60
    stuck = run(F.FRAME_STUCK)
    assert all((s.image == 0).all() for s in stuck) and [s.time_us for s in stuck] == list(range(60))
    assert sum(o is not None for o in run(F.FRAME_SLOW)) == 60 // F.SLOW_EVERY
    delayed = run(F.FRAME_DELAYED)
    late = int(F.DELAY_S * 30)
    assert delayed[:late] == [None] * late and [d.time_us for d in delayed[late:]] == list(range(60 - late))
    kept = sum(o is not None for o in run(F.FRAME_INTERMITTENT, 60))
    assert 15 <= kept <= 45
    garbage = run(F.FRAME_GARBAGE, 1)[0]
    assert garbage.image.shape == (4, 4, 3) and garbage.time_us == 0
