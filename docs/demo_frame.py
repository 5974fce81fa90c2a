"""The README's picture: car-turns, the camera behind the car, the dqn tracker, the viewer's overlays.

.venv/bin/python docs/demo_frame.py   # writes docs/demo-frame.png
"""

import math

import cv2

from skytrack.agent.trackers import make_tracker
from skytrack.ground import wire
from skytrack.sim.camera import Gimbal, Renderer
from skytrack.sim.scenario import load_scenario
from skytrack.sim.world import World
from skytrack.viewer import annotate

sc = load_scenario("car-turns")
world = World(sc)
renderer = Renderer(world.city, sc.lighting, sc.camera, sc.seed)
gimbal = Gimbal(sc.camera)
tracker = make_tracker("cf-dqn")
box = conf = None
for k in range(150):
    world.step(1 / 30)
    t = world.target_states()[0]
    pose = gimbal.pose((t.north - 25 * math.cos(t.yaw), t.east - 25 * math.sin(t.yaw), -22.0), t.yaw)
    img, truths = renderer.render(pose, world.target_states())
    primary = [x for x in truths if x.box][0]
    if k == 0:
        tracker.init(img, primary.box)
        box, conf = primary.box, 1.0
    else:
        box, conf = tracker.update(img)
nan = float("nan")
h = wire.FrameHeader(
    149,
    int(149 / 30 * 1e6),
    0,
    img.shape[1],
    img.shape[0],
    wire.Encoding.BGR8,
    1,
    1,
    0,
    0,
    (nan,) * 3,
    (1.0, 0, 0, 0),
    nan,
    nan,
)
truth = {
    "targets": [{"id": x.id, "box": x.box, "visible_fraction": x.visible_fraction} for x in truths if x.box]
}
track = {"time_us": h.time_us, "box": list(box), "confidence": conf, "action": "tracking"}
cv2.imwrite("docs/demo-frame.png", annotate(img, h, truth, track))
print(box, conf, primary.box)
