"""Train the acquisition detector on simulator frames, labelled by the renderer's ground truth.

Scenes: the built-in scenarios' cities, lit from morning to dusk (hazy half the time), crowded with extra cars
(driving the roads, in a palette of colours) and pedestrians (on the
sidewalks), the parked cars turned into labelled static targets, seen from
random poses (8-45 m up, the camera 25-90 degrees down, any heading) aimed at a
target or at random. A target is labelled when at least 30 % of it is visible.
The held-out scenes use other episode seeds than the training scenes.

    skytrack train-detector      # 4000 scenes, 20 epochs: about 42 minutes on 2 cores
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skytrack.agent.detector import (
    CLASSES,
    INPUT_H,
    INPUT_W,
    STRIDE,
    WEIGHTS,
    Detection,
    build_network,
    decode,
    to_input,
)
from skytrack.agent.metrics import rect_iou
from skytrack.sim.camera import CameraPose, Renderer, camera_rotation
from skytrack.sim.scenario import Behaviour, LightingSpec, TargetKind, TargetSpec, load_scenario
from skytrack.sim.world import World, city_for

PALETTE = [
    (200, 30, 30),
    (230, 230, 230),
    (25, 25, 25),
    (30, 60, 190),
    (160, 160, 165),
    (220, 190, 40),
    (40, 120, 60),
]
LABEL_VISIBLE = 0.3
GRID_W, GRID_H = INPUT_W // STRIDE, INPUT_H // STRIDE


@dataclass
class Scene:
    image: np.ndarray  # BGR 640x480
    boxes: list[tuple[float, float, float, float]]
    kinds: list[str]


# The cities labelled frames and sequences are drawn from: the first six built-in scenarios. Fixed, so that a
# seed gives the same frames and sequences (the shipped weights' and the reported test sets) when scenarios
# are added for the flight policy.
SCENE_SCENARIOS = ("car-follow", "car-straight", "car-turns", "look-alikes", "pedestrian-walk", "under-trees")


def random_lighting(rng: np.random.Generator) -> LightingSpec:
    """Daylight from morning to dusk, hazy half the time (the built-in scenarios span 12:00 clear to 17:30
    in 600 m haze)."""
    haze = float(rng.uniform(300, 2000)) if rng.random() < 0.5 else 0.0
    return LightingSpec(time_of_day_h=float(rng.uniform(7.0, 18.5)), haze_visibility_m=haze)


class SceneMaker:
    """Random labelled frames; the same seed gives the same frames.

    `varied_light`: each crowd is lit by `random_lighting` instead of its scenario's lighting (the detector
    trains so; the tracker's sequences keep their scenarios' light). It draws from its own generator, so the
    poses and crowds of a seed are the same either way.
    """

    def __init__(self, seed: int, varied_light: bool = False) -> None:
        self.rng = np.random.default_rng(seed)
        self.light_rng = np.random.default_rng([seed, 43]) if varied_light else None
        self.names = list(SCENE_SCENARIOS)
        self._renderers: dict[str, Renderer] = {}
        self._world: World | None = None
        self._renderer: Renderer | None = None
        self._left = 0

    def crowded_scenario(self, name: str):
        """The built-in scenario `name` with its city crowded: 14 driving cars, 14 pedestrians, the
        parked cars as targets."""
        base = load_scenario(name)
        parked = city_for(base.world, base.seed).parked
        world_spec = base.world.model_copy(update={"parked_cars": 0})
        rng = self.rng
        half = base.world.size_m / 2 - 20
        targets = [
            TargetSpec(
                id=f"car-{i}",
                kind=TargetKind.CAR,
                behaviour=Behaviour.ROAD,
                colour=PALETTE[rng.integers(len(PALETTE))],
                speed_mps=float(rng.uniform(3, 12)),
                start=(float(rng.uniform(-half, half)), float(rng.uniform(-half, half))),
            )
            for i in range(14)
        ]
        targets += [
            TargetSpec(
                id=f"ped-{i}",
                kind=TargetKind.PEDESTRIAN,
                behaviour=Behaviour.WALK,
                colour=tuple(int(v) for v in rng.integers(20, 235, 3)),
                speed_mps=float(rng.uniform(0.6, 1.8)),
                start=(float(rng.uniform(-half, half)), float(rng.uniform(-half, half))),
            )
            for i in range(14)
        ]
        targets += [
            TargetSpec(
                id=f"parked-{i}",
                kind=TargetKind.CAR,
                behaviour=Behaviour.STATIC,
                colour=PALETTE[rng.integers(len(PALETTE))],
                start=(b.north, b.east),
            )
            for i, b in enumerate(parked)
        ]
        return base.model_copy(update={"world": world_spec, "targets": targets, "primary_target": "car-0"})

    def scene(self) -> Scene:
        rng = self.rng
        if self._world is None or self._left == 0:  # a fresh crowd every 24 views
            name = self.names[rng.integers(len(self.names))]
            scenario = self.crowded_scenario(name)
            self._world = World(scenario, episode_seed=int(rng.integers(1 << 30)))
            self._left = 24
            if self.light_rng is not None:
                self._renderer = Renderer(
                    self._world.city, random_lighting(self.light_rng), scenario.camera, scenario.seed
                )
            else:
                if name not in self._renderers:
                    self._renderers[name] = Renderer(
                        self._world.city, scenario.lighting, scenario.camera, scenario.seed
                    )
                self._renderer = self._renderers[name]
        world = self._world
        self._left -= 1
        for _ in range(int(rng.integers(5, 50))):
            world.step(0.1)
        renderer = self._renderer
        states = world.target_states()
        altitude = float(rng.uniform(8, 45))
        pitch = -math.radians(float(rng.uniform(25, 90)))
        yaw = float(rng.uniform(-math.pi, math.pi))
        if rng.random() < 0.75:
            focus = states[rng.integers(len(states))]
            n, e = focus.north, focus.east
        else:
            n, e = (float(v) for v in rng.uniform(-150, 150, 2))
        ahead = altitude / math.tan(-pitch) if pitch < -0.05 else 0.0
        ahead = min(ahead, 80.0) + float(rng.normal(0, 4))
        pos = np.array([n - ahead * math.cos(yaw), e - ahead * math.sin(yaw), -altitude])
        image, truths = renderer.render(CameraPose(pos, camera_rotation(pitch, yaw), pitch, yaw), states)
        boxes, kinds = [], []
        for t in truths:
            if t.box is not None and t.visible_fraction >= LABEL_VISIBLE and t.box[2] >= 3 and t.box[3] >= 3:
                boxes.append(t.box)
                kinds.append("car" if t.kind == "car" else "pedestrian")
        return Scene(image, boxes, kinds)


def targets_for(scene: Scene, flip: bool) -> tuple[np.ndarray, ...]:
    """CenterNet training targets at stride 4 of the 320x240 input: heatmap, size, offset, mask."""
    heat = np.zeros((len(CLASSES), GRID_H, GRID_W), np.float32)
    size = np.zeros((2, GRID_H, GRID_W), np.float32)
    offset = np.zeros((2, GRID_H, GRID_W), np.float32)
    mask = np.zeros((GRID_H, GRID_W), np.float32)
    sx = INPUT_W / scene.image.shape[1]
    sy = INPUT_H / scene.image.shape[0]
    ys, xs = np.mgrid[0:GRID_H, 0:GRID_W]
    for (x, y, w, h), kind in zip(scene.boxes, scene.kinds):
        if flip:
            x = scene.image.shape[1] - x - w
        cx, cy = (x + w / 2) * sx / STRIDE, (y + h / 2) * sy / STRIDE
        gw, gh = w * sx / STRIDE, h * sy / STRIDE
        ix, iy = min(GRID_W - 1, int(cx)), min(GRID_H - 1, int(cy))
        sigma = max(0.6, 0.15 * math.sqrt(gw * gh))
        c = CLASSES.index(kind)
        heat[c] = np.maximum(heat[c], np.exp(-((xs - ix) ** 2 + (ys - iy) ** 2) / (2 * sigma**2)))
        size[:, iy, ix] = (math.log(max(gw, 0.25)), math.log(max(gh, 0.25)))
        offset[:, iy, ix] = (cx - ix, cy - iy)
        mask[iy, ix] = 1.0
    return heat, size, offset, mask


def _loss(pred, heat, size, offset, mask):
    import torch

    p_heat, p_size, p_off = pred
    p = torch.sigmoid(p_heat).clamp(1e-4, 1 - 1e-4)
    pos = heat.eq(1).float()
    neg = 1 - pos
    pos_loss = (torch.log(p) * (1 - p) ** 2 * pos).sum()
    neg_loss = (torch.log(1 - p) * p**2 * (1 - heat) ** 4 * neg).sum()
    n = pos.sum().clamp(min=1)
    focal = -(pos_loss + neg_loss) / n
    m = mask[:, None]
    reg = (torch.abs(p_size - size) * m).sum() / (m.sum() * 2).clamp(min=1)
    off = (torch.abs(torch.sigmoid(p_off) - offset) * m).sum() / (m.sum() * 2).clamp(min=1)
    return focal + reg + off


def evaluate(detect, scenes: list[Scene], operating: float = 0.35) -> dict:
    """Per class: AP at IoU 0.5 (all-point interpolation) over every detection `detect` returns (give it
    a low threshold), and recall / precision of those scoring at least `operating` (the agent's threshold)."""
    found = [detect(s.image) for s in scenes]  # once per scene, for every class
    report = {}
    for kind in CLASSES:
        scored, n_true = [], 0
        for s, dets in zip(scenes, found):
            truth = np.array([b for b, k in zip(s.boxes, s.kinds) if k == kind], float).reshape(-1, 4)
            n_true += len(truth)
            used = np.zeros(len(truth), bool)
            for d in sorted((d for d in dets if d.kind == kind), key=lambda d: -d.score):
                hit = False
                if len(truth):
                    ious = np.where(used, 0.0, rect_iou(np.tile(d.box, (len(truth), 1)), truth))
                    best = int(ious.argmax())
                    if ious[best] >= 0.5:
                        used[best] = hit = True
                scored.append((d.score, hit))
        scored.sort(key=lambda r: -r[0])
        tp = np.cumsum([hit for _, hit in scored]) if scored else np.zeros(0)
        fp = np.cumsum([not hit for _, hit in scored]) if scored else np.zeros(0)
        recall = tp / max(n_true, 1)
        precision = tp / np.maximum(tp + fp, 1)
        ap = 0.0
        if len(scored):
            mrec = np.concatenate([[0.0], recall, [1.0]])
            mpre = np.concatenate([[1.0], precision, [0.0]])
            mpre = np.maximum.accumulate(mpre[::-1])[::-1]
            ap = float(np.sum((mrec[1:] - mrec[:-1]) * mpre[1:]))
        at = sum(score >= operating for score, _ in scored)  # sorted: the first `at` pass the threshold
        report[kind] = {
            "ap50": ap,
            "recall": float(recall[at - 1]) if at else 0.0,
            "precision": float(precision[at - 1]) if at else 0.0,
            "objects": n_true,
            "detections": at,
            "operating_threshold": operating,
        }
    return report


def held_out_scenes(n: int = 200, seed: int = 0, varied_light: bool = True) -> list[Scene]:
    """The evaluation scenes `train` holds out for a given training seed (lit as `train` lights them, or
    by their scenarios)."""
    maker = SceneMaker(seed + 10_000, varied_light)
    return [maker.scene() for _ in range(n)]


def train(
    images: int = 4000,
    epochs: int = 20,
    eval_images: int = 200,
    seed: int = 0,
    out: Path = WEIGHTS,
    batch: int = 16,
    lr: float = 2e-3,
    threads: int = 2,
    varied_light: bool = True,
    progress=print,
) -> dict:
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    t0 = time.monotonic()
    maker = SceneMaker(seed, varied_light)
    scenes = [maker.scene() for _ in range(images)]
    held_out = held_out_scenes(eval_images, seed, varied_light)
    progress(
        f"rendered {images} training and {eval_images} held-out scenes in {time.monotonic() - t0:.0f} s "
        f"({sum(len(s.boxes) for s in scenes)} labelled objects)"
    )
    inputs = np.stack([to_input(s.image) for s in scenes])
    flipped = inputs[:, :, :, ::-1].copy()
    plain_t = [targets_for(s, False) for s in scenes]
    flip_t = [targets_for(s, True) for s in scenes]
    net = build_network()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    steps = epochs * math.ceil(images / batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.15)
    rng = np.random.default_rng(seed)
    history = []
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(images)
        total = 0.0
        for b in range(0, images, batch):
            idx = order[b : b + batch]
            flip = rng.random(len(idx)) < 0.5
            x = np.where(flip[:, None, None, None], flipped[idx], inputs[idx])
            x = x * rng.uniform(0.75, 1.25, (len(idx), 1, 1, 1)).astype(np.float32)  # exposure
            tg = [flip_t[i] if f else plain_t[i] for i, f in zip(idx, flip)]
            heat, size, offset, mask = (torch.from_numpy(np.stack([t[k] for t in tg])) for k in range(4))
            loss = _loss(net(torch.from_numpy(np.clip(x, 0, 1))), heat, size, offset, mask)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(idx)
        history.append(total / images)
        progress(f"epoch {epoch + 1}/{epochs}: loss {history[-1]:.3f} ({time.monotonic() - t0:.0f} s)")
    net.eval()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(net.state_dict(), out)

    def detect(frame) -> list[Detection]:
        with torch.no_grad():
            heat, size, offset = net(torch.from_numpy(to_input(frame))[None])
        return decode(
            torch.sigmoid(heat)[0].numpy(),
            size[0].numpy(),
            offset[0].numpy(),
            frame.shape[1] / INPUT_W,
            frame.shape[0] / INPUT_H,
            threshold=0.05,
        )

    report = {
        "held_out": evaluate(detect, held_out, operating=0.35),
        "loss": history,
        "images": images,
        "epochs": epochs,
        "seed": seed,
        "seconds": time.monotonic() - t0,
        "weights": str(out),
        "parameters": sum(p.numel() for p in net.parameters()),
    }
    out.with_suffix(".json").write_text(json.dumps(report, indent=1))
    return report
