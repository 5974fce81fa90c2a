"""Train the box refiner (agent.refiner) on crops of simulator sequences, labelled by the renderer's tight
truth.

Per visible frame of a rendered sequence (skytrack.training.tracker.SequenceMaker, tight boxes: loose 1), a
few
boxes around the truth, moved and resized at random the way a tracker errs (its size lags a zooming camera,
its aspect a turning car), are cropped as the refiner sees them at run time; the label is the truth in the
crop's units. The network learns the regression with a smooth-L1 loss; held-out sequences (other seeds) give
the IoU it reaches from such boxes.

    skytrack train-refiner   # 360 sequences, about 15 min on 2 cores; writes agent/weights/refiner.npz
"""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from skytrack.agent.boxdqn import refiner
from skytrack.agent.metrics import rect_iou

SAMPLES = 6  # boxes per visible frame
DATA_SEED = 30_000  # the refiner's sequences: seeds from here (train-tracker's held-out set is 10000)


def _sequences_data(seed: int, count: int, frames: int) -> tuple[np.ndarray, np.ndarray]:
    from skytrack.training.tracker import SequenceMaker

    maker = SequenceMaker(seed, loose=1.0)
    rng = np.random.default_rng(seed + 1)
    crops, labels = [], []
    for _ in range(count):
        seq = maker.sequence(frames)
        for image, gt in zip(seq.images, seq.groundtruth):
            if np.isnan(gt).any():
                continue
            for _ in range(SAMPLES):
                box = refiner.perturb(gt, rng)
                crops.append(refiner.crop_for(image, box))
                labels.append(refiner.encode(box, gt))
    return np.array(crops, np.uint8), np.array(labels, np.float32)


def make_data(sequences: int, frames: int, seed: int, jobs: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(N, S, S, 3) uint8 crops and (N, 4) labels from `sequences` rendered sequences, in `jobs` processes
    (process k renders its share from seed + 1000 k: the data depends on `jobs`; the shipped weights used
    2)."""
    per = [sequences // jobs + (1 if k < sequences % jobs else 0) for k in range(jobs)]
    with ProcessPoolExecutor(jobs) as pool:
        parts = list(pool.map(_sequences_data, [seed + 1000 * k for k in range(jobs)], per, [frames] * jobs))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def held_out_iou(weights: dict[str, np.ndarray], crops: np.ndarray, labels: np.ndarray) -> dict:
    """Mean IoU with the truth of the perturbed boxes as they are and after one refinement (the crops' own
    box is the unit box around the origin)."""
    net = refiner.NumpyRefiner(weights)
    pred = np.array([net(c) for c in crops])
    unit = np.tile([-0.5, -0.5, 1.0, 1.0], (len(labels), 1))

    def boxes(code):
        w, h = np.exp(code[:, 2]), np.exp(code[:, 3])
        return np.stack([code[:, 0] - w / 2, code[:, 1] - h / 2, w, h], axis=1)

    truth = boxes(labels)
    return {
        "iou_before": float(rect_iou(unit, truth).mean()),
        "iou_after": float(rect_iou(boxes(pred), truth).mean()),
    }


def calibrate(weights: dict[str, np.ndarray], sequences: int, seed: int, percentile: float = 5.0) -> dict:
    """The refiner's check (agent.refiner.check) on the first frames of `sequences` rendered sequences, boxed
    in benchmark annotators' looser style as `make-sequences` writes them: its `percentile` becomes the
    weights' check_iou, the figure a sequence's first frame must reach for the tracker to use the refiner."""
    from skytrack.training.tracker import LOOSE, SequenceMaker

    net = refiner.NumpyRefiner(weights)
    maker = SequenceMaker(seed, loose=LOOSE)
    ious = []
    for _ in range(sequences):
        seq = maker.sequence(1)
        ious.append(refiner.check(net, seq.images[0], seq.groundtruth[0])[0])
    return {
        "check_iou": float(np.percentile(ious, percentile)),
        "percentile": percentile,
        "first_frames": sequences,
        "median": float(np.median(ious)),
    }


def train(
    sequences: int = 360,
    test_sequences: int = 40,
    frames: int = 60,
    epochs: int = 12,
    seed: int = 0,
    out: Path = refiner.WEIGHTS,
    threads: int = 2,
    jobs: int = 2,
    calibration_frames: int = 80,
    progress=print,
) -> dict:
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    start = time.time()
    crops, labels = make_data(sequences, frames, DATA_SEED + 10 * seed, jobs)
    test_crops, test_labels = make_data(test_sequences, frames, DATA_SEED + 10 * seed + 5_000, jobs)
    progress(f"data: {len(crops)} training crops, {len(test_crops)} held-out, {time.time() - start:.0f} s")
    net = refiner.build_network()
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3, weight_decay=1e-4)
    x_all = torch.from_numpy(crops)
    y_all = torch.from_numpy(labels)
    steps = epochs * math.ceil(len(crops) / 256)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=2e-3, total_steps=steps)
    gen = torch.Generator().manual_seed(seed)
    for epoch in range(epochs):
        net.train()
        order = torch.randperm(len(crops), generator=gen)
        total = 0.0
        for k in range(0, len(order), 256):
            idx = order[k : k + 256]
            x = refiner.to_tensor(x_all[idx])
            if torch.rand(1, generator=gen).item() < 0.5:  # mirrored crops: the label's x offset flips
                x = x.flip(3)
                y = y_all[idx].clone()
                y[:, 0] = -y[:, 0]
            else:
                y = y_all[idx]
            loss = torch.nn.functional.smooth_l1_loss(net(x), y, beta=0.05)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
        weights = refiner.export(net)
        report = held_out_iou(weights, test_crops, test_labels)
        progress(
            f"epoch {epoch + 1}/{epochs}: loss {total / len(crops):.4f}, held-out IoU "
            f"{report['iou_before']:.3f} -> {report['iou_after']:.3f}"
        )
    calibration = calibrate(weights, calibration_frames, DATA_SEED + 10 * seed + 5_000)
    progress(
        f"check: {calibration['percentile']:.0f} % of {calibration['first_frames']} simulator first frames "
        f"reach IoU {calibration['check_iou']:.3f} (median {calibration['median']:.3f})"
    )
    weights["check_iou"] = np.array(calibration["check_iou"], np.float32)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **weights)
    result = {
        "sequences": sequences,
        "test_sequences": test_sequences,
        "frames": frames,
        "epochs": epochs,
        "seed": seed,
        "training_crops": len(crops),
        "held_out": report,
        "calibration": calibration,
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "seconds": time.time() - start,
    }
    out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    return result
