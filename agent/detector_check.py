"""A tracker checked by the agent's detector: is the target still under the box, and if not, where is it?

Every CHECK_EVERY frames the detector scores the frame. The box's objectness is the best score of the
target's class among detections whose centre lies in the box (the detector run with a low threshold, so
that a dim target still scores). It is judged against the target's usual objectness, a running mean over
the checks that found it, starting from the first frame's box. Below CHECK_RATIO of it on STRIKES checks in
a row, the box is taken to lie on something else, and from then on every check that still finds nothing
under the box looks for the target among the detections around it: the best-scoring detection of the
target's class, at least CHECK_RATIO of the usual objectness, of about the target's size (SIZE_RANGE) and
within REACH sizes of the box. The tracker's box is moved there (`move_to`), on the detector's evidence
alone. A target the detector cannot see at the start (objectness below MIN_USUAL) is not checked, and with
no detector (None) nothing is.

Why: at dusk the Siamese tracker slides off a white car onto the road or pavement beside it, mostly as the
car drives under a tree's crown, and stays there, confident (car-dusk-trees). The Siamese score itself does
not tell the car from that background, so neither its re-detection nor a check that hands the choice back
to it (tried: docs/tracking.md) ends those spells. The detector trained in varied light does tell them:
on probed closed-loop validation frames (seeds 100-108, every 15th frame), the box's objectness on the
dusk car had its 10th percentile at 0.22-0.27 and off it its 90th at 0.03-0.17; when the car came out of
the crown it was detected at 0.15-0.43, 0.8-3.3 box sizes from the drifted box.

With `follow`, the check also follows the target's own detection from check to check, as tracking by
detection does: where it is and how fast it moves across the frame, learnt only at clear checks (no other
detection of the class within CLEAR sizes) and extrapolated through crossings. When the box ends up more
than SWITCH_FAR sizes from where the target was heading and a detection lies within SWITCH_NEAR of that,
the box has gone with another car: it is moved to that detection (`move_to(..., settle=True)`, so that the
Siamese re-detection does not take it straight back). Why: the Siamese cue cannot tell two cars of one model
apart, and where such a car crosses the target (car-turns' oncoming red car, look-alikes) the box goes with
it about half the time; the check above passes, for a car is under the box.

With `colour`, the check also compares the box's colours with the first frame's target's
(agent.colour_signature): a box whose likeness to them is below COLOUR_OFF does not count as on the target,
even with a car under it, and the detections it may be moved (or, with `follow`, switched) to must be alike
at least COLOUR_ON. Those it may be moved to are also sized against the target's usual detection rather
than the box; where the box is on a car of other colours, they may lie anywhere in the frame; and a move
settles the Siamese tracker (as a switch does). Why: the detector's word is "a car", and where the target
drives under crowns as a car of another colour passes, the Siamese box can leave with that car (car-turns:
a blue car past the red target), and its re-detection takes it back there after a move; on probed frames
the box on the other car had likeness 0.0, the half-hidden target 0.45-0.95. And a box that slid onto a
crown can grow over it to three times the car, so that the car, found 1.6 box sizes away, was refused as
too small (car-dusk-trees); after a move, the Siamese re-detection took the box straight back onto a crown,
seven times in 20 s (validation seed 103: 67.3 % in view with moves unsettled, 98.6 % settled).
All of this applies only to a coloured target (colour_signature.coloured: at least MIN_COLOURED of its
signature in hue bins): a white, grey or black car's colours are greys, which the road and pavement share
at dusk, and for it the check is as without `colour`.

With `quick`, the check looks every QUICK_EVERY frames instead (the followed detection held and the usual
objectness averaged over the same time as before), so a box that slid off the target is doubted within a
third of a second (two looks; two thirds without `quick`); until QUICK_FULL_AFTER looks in a row found
nothing under the box, it searches only within QUICK_REACH sizes of it, after that within REACH. Why: at
dusk a quicker doubt finds the white car beside the drifted box before it is out of reach (development seeds
136-145: 73.4 -> 85.1 % in view), while the near search keeps a car hidden under a crown for more than a
third of a second from having its box moved to another car further off (searching within REACH at once:
under trees 97.8 -> 73.4 %). It still re-rolls runs both ways, but on 100 validation runs never flown before
it gained 2.18 points in view (standard error 1.22), no scenario worse (docs/tracking.md): `dqn-quick` was
the flight's default tracking unit until `dqn-ground` (below).

With `ground`, the check also reads the camera's pose (`see_camera`: the frame's header over Zenoh, the
simulator's camera in training and evaluation) and follows the target on the ground (agent.ground_plane,
agent.ground_track): the followed detection is extrapolated there rather than in the frame, a box the
detector no longer confirms that fell behind where the target could have braked to is sent on where the
target was heading, and the check moves the box only to a detection where the target could have driven
since the detector last confirmed it. Why: at dusk the Siamese box sticks to the road under a crown while
the car drives on at 10 m/s (docs/tracking.md, "The ground under the box"). Without a pose (a real camera
that sends none) it checks as without `ground`. `dqn-ground` is the flight's default tracking unit.
"""

from __future__ import annotations

import math

import numpy as np

from skytrack.agent.colour_signature import coloured, likeness, signature
from skytrack.agent.detector import Detection, Detector, nearest
from skytrack.agent.ground_plane import CameraView
from skytrack.agent.ground_track import GroundTrack
from skytrack.agent.interfaces import Box, Tracker

CHECK_EVERY = 10  # frames (a third of a second at the simulator's 30 Hz)
CHECK_RATIO = 0.5
STRIKES = 2
MIN_USUAL = 0.08
USUAL_RATE = 0.2
DETECT_THRESHOLD = 0.02
REACH = 4.0  # box sizes (the geometric mean of its sides)
SIZE_RANGE = 2.0  # a candidate's size within this factor of the box's (with `colour`: the target's)
# The target's own detection, followed from check to check (`follow`):
CLEAR = 1.5  # sizes: no other detection of the class this near the box's own, or the check is a crossing
SWITCH_FAR = 1.0  # sizes: the box this far from where the target's detection was heading...
SWITCH_NEAR = 0.5  # ...and a detection this near it: the box is on another one
TRACK_HOLD = 3  # checks without a clear look (a second) before the followed detection is dropped
VELOCITY_RATE = 0.5
# The target's colours (`colour`):
COLOUR_OFF = 0.25  # likeness below this: the box is not on the target, whatever is under it
COLOUR_ON = 0.5  # likeness a detection needs to be taken for the target
# Checking twice as often (`quick`), with the same doubt in time: the first searches only near the box
QUICK_EVERY = 5  # frames
QUICK_REACH = 2.0  # box sizes, until...
QUICK_FULL_AFTER = 4  # ...this many looks in a row with nothing under the box (two thirds of a second)
QUICK_USUAL_RATE = 0.106  # per look: the same time constant as USUAL_RATE every CHECK_EVERY frames


def _centred_in(d: Detection, box) -> bool:
    x, y, w, h = box
    cx, cy = d.centre
    return x <= cx <= x + w and y <= cy <= y + h


def _centre(box) -> tuple[float, float]:
    x, y, w, h = box
    return x + w / 2, y + h / 2


def _size(box) -> float:
    return math.sqrt(box[2] * box[3])


def under(detections: list[Detection], box, kinds: tuple[str, ...]) -> Detection | None:
    """The best-scoring detection of one of `kinds` whose centre lies in `box` (its objectness), or None."""
    best = None
    for d in detections:
        if d.kind in kinds and _centred_in(d, box) and (best is None or d.score > best.score):
            best = d
    return best


def _others(detections: list[Detection], box, kinds: tuple[str, ...], least: float, size: float):
    """The detections of `kinds` not centred in `box`, scoring at least `least`, of about `size` (none of a
    degenerate size: a detector may give a box of no width)."""
    if not size > 0:
        return
    for d in detections:
        if d.kind in kinds and d.score >= least and not _centred_in(d, box):
            if 1 / SIZE_RANGE <= _size(d.box) / size <= SIZE_RANGE:
                yield d


def candidate(
    detections: list[Detection],
    box,
    kinds: tuple[str, ...],
    least: float,
    size: float | None = None,
    reach: float = REACH,
) -> Detection | None:
    """The best-scoring detection of `kinds` outside `box`, scoring at least `least`, of about `size` (the
    box's if None) and within `reach` of the larger of the two sizes from its centre; or None."""
    size = _size(box) if size is None else size
    reach = reach * max(size, _size(box))
    best = None
    for d in _others(detections, box, kinds, least, size):
        if math.dist(d.centre, _centre(box)) <= reach and (best is None or d.score > best.score):
            best = d
    return best


class Followed:
    """Where the target's own detection was and where it was heading, in frame pixels a frame: updated only
    at clear checks (no other detection of the class near it), and extrapolated through crossings. Given the
    camera's view (`ground`), it is followed on the ground instead, in metres a frame, and its heading is
    where that ground point is seen now."""

    def __init__(self, d: Detection, frame: int, view: CameraView | None = None):
        self.centre, self.size, self.frame = np.array(d.centre), _size(d.box), frame
        self.velocity: np.ndarray | None = None  # (not seen moving yet)
        self.held = 0
        self.ground = view.to_ground(d.centre) if view is not None else None
        self.ground_velocity: np.ndarray | None = None

    def heading(self, frame: int, view: CameraView | None = None) -> np.ndarray:
        if self.ground is not None and view is not None:
            ahead = self.ground
            if self.ground_velocity is not None:
                ahead = ahead + self.ground_velocity * (frame - self.frame)
            seen = view.to_pixel(ahead)
            if seen is not None:
                return seen
        if self.velocity is None:
            return self.centre.copy()
        return self.centre + self.velocity * (frame - self.frame)

    def see(self, d: Detection, frame: int, view: CameraView | None = None) -> None:
        now = np.array(d.centre)
        gap = max(frame - self.frame, 1)
        seen = (now - self.centre) / gap
        if self.velocity is None:
            self.velocity = seen
        else:
            self.velocity = self.velocity + VELOCITY_RATE * (seen - self.velocity)
        ground = view.to_ground(d.centre) if view is not None else None
        if ground is not None and self.ground is not None:
            moved = (ground - self.ground) / gap
            if self.ground_velocity is None:
                self.ground_velocity = moved
            else:
                self.ground_velocity = self.ground_velocity + VELOCITY_RATE * (moved - self.ground_velocity)
        elif ground is None:
            self.ground_velocity = None
        self.ground = ground
        self.centre, self.size, self.frame, self.held = now, _size(d.box), frame, 0


def switched(
    detections: list[Detection],
    box,
    followed: Followed,
    frame: int,
    kinds: tuple[str, ...],
    least: float,
    view: CameraView | None = None,
) -> Detection | None:
    """The detection of `kinds` the followed target is heading for, when the box has left it for another: the
    box more than SWITCH_FAR sizes from the heading and a detection (scoring at least `least`, of about the
    target's size) within SWITCH_NEAR of it; or None."""
    heading, size = followed.heading(frame, view), followed.size
    if math.dist(_centre(box), heading) <= SWITCH_FAR * size:
        return None
    others = list(_others(detections, box, kinds, least, size))
    return nearest(others, heading, max_distance=SWITCH_NEAR * size)


def clear(detections: list[Detection], mine: Detection, kinds: tuple[str, ...], least: float) -> bool:
    """No other detection of `kinds` scoring at least `least` within CLEAR sizes of `mine`."""
    reach = CLEAR * _size(mine.box)
    return not any(
        d is not mine and d.kind in kinds and d.score >= least and math.dist(d.centre, mine.centre) < reach
        for d in detections
    )


class DetectorChecked(Tracker):
    """`inner`, with the detector's check; `inner` must have `move_to(box)` (the Siamese tracker has)."""

    def __init__(
        self,
        inner: Tracker,
        detector: Detector | None,
        kinds: tuple[str, ...] = ("car", "pedestrian"),
        name: str | None = None,
        follow: bool = False,
        colour: bool = False,
        quick: bool = False,
        ground: bool = False,
    ):
        if not hasattr(inner, "move_to"):
            raise ValueError(f"{inner.name}: the detector check needs a tracker whose box can be moved")
        self.inner, self.detector, self.kinds = inner, detector, kinds
        self.follow, self.colour = follow, colour
        # how often it looks, and per look: how long the followed detection is held, how fast the usual learns
        if quick:
            self.every, self.hold = QUICK_EVERY, TRACK_HOLD * CHECK_EVERY // QUICK_EVERY
            self.usual_rate = QUICK_USUAL_RATE
        else:
            self.every, self.hold, self.usual_rate = CHECK_EVERY, TRACK_HOLD, USUAL_RATE
        self.quick, self.ground = quick, ground
        self.view: CameraView | None = None  # (the camera's, for this frame; `ground` only)
        self.name = name or f"{inner.name}-checked"

    def __getattr__(self, name):  # (the inner tracker's counters: redetections, decided, ...)
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def redetections(self) -> int:
        """The box's jumps: the inner tracker's re-detections and the check's moves (closed-loop counts)."""
        return self.inner.redetections + self.moves + self.switches + self.coasts

    def init(self, image: np.ndarray, box: Box) -> None:
        self.inner.init(image, box)
        found = self.detector.detect(image) if self.detector is not None else []
        mine = under(found, box, self.kinds)
        self.usual = mine.score if mine is not None else 0.0
        self.kind = (mine.kind,) if mine is not None else self.kinds
        self.checking = self.usual >= MIN_USUAL
        self.frames = self.strikes = self.doubts = self.moves = self.switches = self.coasts = 0
        self.track = GroundTrack()  # (`ground`)
        self.colours = signature(image, box) if self.colour else None
        if not coloured(self.colours):  # (a white, grey or black target: colour does not tell it apart)
            self.colours = None
        self.size = _size(mine.box) if mine is not None else _size(box)  # the target's detection's, as usual
        self.followed: Followed | None = None
        if self.follow and self.checking and clear(found, mine, self.kind, CHECK_RATIO * self.usual):
            self.followed = Followed(mine, 0, self.view)

    def see_camera(self, view: CameraView | None) -> None:
        """The camera's view of the next frame (with `ground`; ignored without)."""
        if self.ground:
            self.view = view

    def _on_ground(self, pixel) -> np.ndarray | None:
        return self.view.to_ground(pixel) if self.view is not None else None

    def _coast(self, box) -> Box:
        """`box`, or (`ground`) where the target was heading on the ground if the box was left behind."""
        if not self.ground or self.view is None:
            return box
        ahead = self.track.left_behind(self._on_ground(_centre(box)), self.frames)
        seen = self.view.to_pixel(ahead) if ahead is not None else None
        if seen is None:
            return box
        self.coasts += 1
        w, h = box[2], box[3]
        moved = self.inner.move_to((seen[0] - w / 2, seen[1] - h / 2, w, h), settle=True)
        return tuple(float(v) for v in moved)

    def _alike(self, image: np.ndarray, box, least: float) -> bool:
        """`box`'s colours are at least `least` like the target's (always, without `colour`)."""
        return self.colours is None or likeness(signature(image, box), self.colours) >= least

    def update(self, image: np.ndarray) -> tuple[Box, float]:
        box, confidence = self.inner.update(image)
        self.frames += 1
        if not self.checking or self.frames % self.every or confidence <= 0.0:
            return box, confidence
        found = self.detector.detect(image)
        least = CHECK_RATIO * self.usual
        mine = under(found, box, self.kind)
        on_colour = self._alike(image, box, COLOUR_OFF)
        by_colour = self.colours is not None  # (`colour`, and the target is coloured)
        if by_colour:  # (only those a move or switch could take: of the class, scoring at least `least`)
            targets = [
                d
                for d in found
                if d.kind in self.kind and d.score >= least and self._alike(image, d.box, COLOUR_ON)
            ]
        else:
            targets = found
        if self.follow:
            there = self._follow(found, targets, box, mine if on_colour else None, least)
            if there is not None:
                self.switches += 1
                self.strikes = 0
                return tuple(float(v) for v in self.inner.move_to(there.box, settle=True)), confidence
        # a car clearly under the box, but of other colours than the target's: the box is on another car
        other_car = mine is not None and mine.score >= least and not on_colour
        score = mine.score if mine is not None and on_colour else 0.0
        if score >= least:
            self.strikes = 0
            if self.ground:
                self.track.confirm(self._on_ground(mine.centre), self.frames)
            self.usual += self.usual_rate * (score - self.usual)
            self.size += self.usual_rate * (_size(mine.box) - self.size)
            return box, confidence
        self.strikes += 1
        if self.strikes < STRIKES:
            return box, confidence
        if self.strikes == STRIKES:
            self.doubts += 1
        size = self.size if by_colour else None  # (the box's, without the colour check)
        reach = QUICK_REACH if self.quick and self.strikes < QUICK_FULL_AFTER else REACH
        if self.ground:  # (only where the target could have driven since the detector last confirmed it)
            targets = [d for d in targets if self.track.could_reach(self._on_ground(d.centre), self.frames)]
        there = candidate(targets, box, self.kind, least, size, math.inf if other_car else reach)
        if there is None:
            return self._coast(box), confidence
        self.moves += 1
        self.strikes = 0
        if self.follow:
            self.followed = Followed(there, self.frames, self.view)
        moved = self.inner.move_to(there.box, settle=by_colour)
        return tuple(float(v) for v in moved), confidence

    def _follow(
        self, found: list[Detection], targets: list[Detection], box, mine: Detection | None, least: float
    ) -> Detection | None:
        """Follow the target's own detection (`mine`, None where the box is not on it); the one of `targets`
        it is heading for if the box has left it, else None."""
        seen = mine is not None and mine.score >= least and clear(found, mine, self.kind, least)
        if self.followed is None:
            if seen:
                self.followed = Followed(mine, self.frames, self.view)
            return None
        there = switched(targets, box, self.followed, self.frames, self.kind, least, self.view)
        if there is not None:
            self.followed.see(there, self.frames, self.view)
            return there
        if seen:
            self.followed.see(mine, self.frames, self.view)
        else:
            self.followed.held += 1
            if self.followed.held > self.hold:
                self.followed = None
        return None
