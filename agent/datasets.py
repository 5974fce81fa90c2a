"""Tracking benchmarks on disk: OTB, UAV123 and VisDrone-SOT layouts.

    OTB        ROOT/SEQ/img/0001.jpg ...       ROOT/SEQ/groundtruth_rect.txt
    UAV123     ROOT/data_seq/UAV123/SEQ/*.jpg  ROOT/anno/UAV123/SEQ.txt
    VisDrone   ROOT/sequences/SEQ/img*.jpg     ROOT/annotations/SEQ.txt

Ground truth is one `x,y,w,h` line per image (commas, tabs or spaces), NaN
where the target is absent. Anything malformed fails with the file, the line
and what was expected.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp"}


class DatasetError(ValueError):
    """A benchmark folder or file that cannot be read; the message says which and why."""


@dataclass(frozen=True)
class Sequence:
    name: str
    frames: list[Path]
    groundtruth: np.ndarray  # (N, 4) x, y, w, h; NaN rows where the target is absent
    gt_path: Path

    def image(self, i: int) -> np.ndarray:
        img = cv2.imread(str(self.frames[i]), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{self.frames[i]}: cannot be read as an image")
        return img


def read_groundtruth(path: Path) -> np.ndarray:
    rows = []
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ground truth ({exc.strerror})") from None
    for no, line in enumerate(lines, 1):
        if not line.strip():
            continue
        parts = [p for p in re.split(r"[,\s]+", line.strip()) if p]
        if len(parts) < 4:
            raise DatasetError(f"{path}:{no}: expected 4 numbers x,y,w,h, got {line.strip()!r}")
        try:
            values = [float(p) for p in parts[:4]]
        except ValueError:
            raise DatasetError(f"{path}:{no}: expected 4 numbers x,y,w,h, got {line.strip()!r}") from None
        if not np.isnan(values).any() and (values[2] < 0 or values[3] < 0):
            raise DatasetError(f"{path}:{no}: width and height must not be negative, got {line.strip()!r}")
        rows.append(values)
    if not rows:
        raise DatasetError(f"{path}: no ground-truth lines")
    return np.array(rows, float)


def _images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise DatasetError(f"{folder}: image folder is missing")
    frames = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not frames:
        raise DatasetError(f"{folder}: no images")
    return frames


def _sequence(name: str, frames: list[Path], gt_path: Path) -> Sequence:
    gt = read_groundtruth(gt_path)
    if len(gt) < len(frames):
        raise DatasetError(
            f"{gt_path}: {len(gt)} ground-truth lines for {len(frames)} images (short by "
            f"{len(frames) - len(gt)})"
        )
    if len(gt) > len(frames):
        raise DatasetError(
            f"{gt_path}: {len(gt)} ground-truth lines but only {len(frames)} images in {frames[0].parent}"
        )
    if np.isnan(gt[0]).any():
        raise DatasetError(f"{gt_path}:1: the first frame needs a box to initialise trackers")
    return Sequence(name, frames, gt, gt_path)


def detect_layout(root: Path) -> str:
    if not root.is_dir():
        raise DatasetError(f"{root}: no such folder")
    if (root / "data_seq").is_dir() and (root / "anno").is_dir():
        return "uav123"
    if (root / "sequences").is_dir() and (root / "annotations").is_dir():
        return "visdrone"
    if any((d / "groundtruth_rect.txt").exists() for d in root.iterdir() if d.is_dir()):
        return "otb"
    raise DatasetError(f"{root}: not an OTB, UAV123 or VisDrone-SOT layout (see agent/datasets.py)")


def load_sequences(root: Path, names: list[str] | None = None) -> list[Sequence]:
    """Every sequence under root (or those named), checked: counts, lines, image sizes."""
    root = Path(root)
    layout = detect_layout(root)
    found: list[tuple[str, list[Path] | Path, Path]] = []
    if layout == "otb":
        for d in sorted(p for p in root.iterdir() if (p / "groundtruth_rect.txt").exists()):
            found.append((d.name, d / "img", d / "groundtruth_rect.txt"))
    elif layout == "uav123":
        anno = root / "anno" / "UAV123"
        anno = anno if anno.is_dir() else root / "anno"
        for gt in sorted(anno.glob("*.txt")):
            seq_dir = root / "data_seq" / "UAV123" / gt.stem
            found.append((gt.stem, seq_dir if seq_dir.is_dir() else root / "data_seq" / gt.stem, gt))
    else:
        for gt in sorted((root / "annotations").glob("*.txt")):
            found.append((gt.stem, root / "sequences" / gt.stem, gt))
    if names:
        missing = set(names) - {n for n, _, _ in found}
        if missing:
            raise DatasetError(f"{root}: no sequence named {', '.join(sorted(missing))}")
        found = [f for f in found if f[0] in names]
    if not found:
        raise DatasetError(f"{root}: no sequences found ({layout} layout)")
    sequences = []
    for name, folder, gt in found:
        frames = _images(folder)
        seq = _sequence(name, frames, gt)
        _check_sizes(seq)
        sequences.append(seq)
    return sequences


def _check_sizes(seq: Sequence) -> None:
    """All images of a sequence have one size (headers only: fast)."""
    first = None
    for path in seq.frames:
        size = _image_size(path)
        if first is None:
            first = size
        elif size != first:
            raise DatasetError(
                f"{path}: image is {size[0]}x{size[1]}, the sequence's first is {first[0]}x{first[1]}"
            )


def _image_size(path: Path) -> tuple[int, int]:
    with open(path, "rb") as f:
        head = f.read(64 * 1024)
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(head):
            if head[i] != 0xFF:
                i += 1
                continue
            marker = head[i + 1]
            if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
                return int.from_bytes(head[i + 7 : i + 9], "big"), int.from_bytes(head[i + 5 : i + 7], "big")
            i += 2 + int.from_bytes(head[i + 2 : i + 4], "big")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: cannot be read as an image")
    return img.shape[1], img.shape[0]
