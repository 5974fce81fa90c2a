"""The detector check (agent.detector_check): a box left on the background goes to the target the detector
finds near it; a box on the target stays."""

from __future__ import annotations

import numpy as np
import pytest

from skytrack.agent import detector_check as dc
from skytrack.agent.detector import Detection
from skytrack.agent.metrics import rect_iou
from skytrack.agent.trackers import make_tracker
from tests.test_siamdqn import _scene


def test_objectness_reads_the_best_detection_of_the_class_centred_in_the_box():
    found = [
        Detection((10, 10, 20, 10), "car", 0.4),
        Detection((12, 10, 20, 10), "car", 0.7),
        Detection((10, 10, 20, 10), "pedestrian", 0.9),
        Detection((100, 100, 20, 10), "car", 0.95),  # (not in the box)
    ]
    assert dc.under(found, (5, 5, 40, 20), ("car",)) is found[1]
    assert dc.under(found, (5, 5, 40, 20), ("car", "pedestrian")) is found[2]
    assert dc.under(found, (200, 200, 10, 10), ("car",)) is None


def test_a_candidate_is_the_best_of_its_class_outside_the_box_near_it_and_of_its_size():
    box = (100, 100, 20, 20)  # size 20: within REACH 4, 80 pixels of its centre (110, 110)
    near = Detection((140, 100, 20, 20), "car", 0.3)
    better = Detection((60, 110, 24, 18), "car", 0.5)
    found = [
        near,
        better,
        Detection((100, 100, 20, 20), "car", 0.9),  # under the box: not elsewhere
        Detection((300, 100, 20, 20), "car", 0.9),  # too far
        Detection((130, 130, 80, 80), "car", 0.9),  # four times the size
        Detection((130, 130, 20, 20), "pedestrian", 0.9),  # another class
        Detection((80, 80, 20, 20), "car", 0.1),  # too weak
    ]
    assert dc.candidate(found, box, ("car",), 0.2) is better
    assert dc.candidate(found, box, ("car",), 0.4) is better
    assert dc.candidate([near], box, ("car",), 0.4) is None
    assert dc.candidate([], box, ("car",), 0.0) is None


def test_a_candidate_may_be_sized_against_the_target_rather_than_a_box_grown_over_a_crown():
    grown = (100, 100, 90, 90)  # three times the target's size 30
    car = Detection((260, 140, 30, 30), "car", 0.5)  # 130 pixels from the box's centre: 1.4 box sizes
    assert dc.candidate([car], grown, ("car",), 0.2) is None  # (a third of the box's size)
    assert dc.candidate([car], grown, ("car",), 0.2, size=30.0) is car
    far = Detection((600, 400, 30, 30), "car", 0.5)
    assert dc.candidate([far], grown, ("car",), 0.2, size=30.0) is None
    assert dc.candidate([far], grown, ("car",), 0.2, size=30.0, reach=np.inf) is far


def test_the_followed_detection_heads_on_at_the_speed_it_was_seen_moving():
    followed = dc.Followed(Detection((100, 100, 20, 20), "car", 0.5), frame=0)
    assert np.allclose(followed.heading(10), (110, 110))  # (not seen moving yet)
    followed.see(Detection((140, 100, 20, 20), "car", 0.5), frame=10)  # 4 pixels a frame to the right
    assert np.allclose(followed.velocity, (4, 0)) and np.allclose(followed.heading(20), (190, 110))
    followed.see(Detection((160, 100, 20, 20), "car", 0.5), frame=20)  # then 2: the mean of the two
    expected = 4 + dc.VELOCITY_RATE * (2 - 4)
    assert np.allclose(followed.velocity, (expected, 0))


def test_a_box_far_from_where_the_target_was_heading_has_switched_to_another_car():
    followed = dc.Followed(Detection((100, 100, 20, 20), "car", 0.5), frame=0)
    followed.velocity = np.array([4.0, 0.0])  # heading for (150, 110) at frame 10
    target = Detection((138, 102, 20, 18), "car", 0.5)
    other = Detection((100, 100, 20, 20), "car", 0.8)  # under the box, which stayed
    found = [target, other, Detection((145, 100, 20, 20), "pedestrian", 0.9)]
    assert dc.switched(found, (100, 100, 20, 20), followed, 10, ("car",), 0.3) is target
    # the box where the target was heading: no switch; nothing near the heading, or too weak: none either
    assert dc.switched(found, (135, 100, 20, 20), followed, 10, ("car",), 0.3) is None
    assert dc.switched([other], (100, 100, 20, 20), followed, 10, ("car",), 0.3) is None
    assert dc.switched(found, (100, 100, 20, 20), followed, 10, ("car",), 0.6) is None


def test_a_followed_detection_of_no_size_finds_no_switch_rather_than_failing():
    followed = dc.Followed(Detection((100, 100, 0, 20), "car", 0.5), frame=0)  # (a detector's degenerate box)
    found = [Detection((100, 100, 20, 20), "car", 0.8)]
    assert dc.switched(found, (300, 300, 20, 20), followed, 10, ("car",), 0.3) is None


def test_a_check_is_clear_when_no_other_detection_of_the_class_is_near():
    mine = Detection((100, 100, 20, 20), "car", 0.6)
    beside = Detection((125, 100, 20, 20), "car", 0.5)  # 25 pixels: within CLEAR sizes
    assert not dc.clear([mine, beside], mine, ("car",), 0.3)
    assert dc.clear([mine, beside], mine, ("car",), 0.55)  # (too weak to count)
    assert dc.clear([mine, beside], mine, ("pedestrian",), 0.3)
    assert dc.clear([mine, Detection((200, 100, 20, 20), "car", 0.9)], mine, ("car",), 0.3)


class ScriptedDetector:
    """The detector's interface, answering what each call's frame holds: the true box of a synthetic scene."""

    def __init__(self, boxes, score=0.6):
        self.boxes, self.score, self.calls = boxes, score, 0

    def detect(self, frame):
        boxes = np.array(self.boxes[self.calls], float).reshape(-1, 4)
        self.calls += 1
        seen = [b for b in boxes if not np.isnan(b).any()]
        return [Detection(tuple(float(v) for v in b), "car", self.score) for b in seen]


def _checked(boxes):
    """dqn, the frames' detector scripted to find the true box of the frame at each check."""
    at = [0] + [i for i in range(1, len(boxes)) if i % dc.CHECK_EVERY == 0]
    return dc.DetectorChecked(make_tracker("dqn"), ScriptedDetector(boxes[at]))


def test_a_box_on_the_target_is_left_alone():
    frames, boxes = _scene(n=55)
    checked = _checked(boxes)
    checked.init(frames[0], tuple(boxes[0]))
    for frame in frames[1:]:
        checked.update(frame)
    assert checked.checking and checked.kind == ("car",)
    assert checked.doubts == 0 and checked.moves == 0 and checked.usual == pytest.approx(0.6)


def test_a_box_the_detector_finds_nothing_under_goes_to_the_target_it_finds_near():
    """The detector sees the car 50 pixels below where the tracker's box follows the patch. Two checks in a
    row find nothing under the box; the second also finds the car within reach: the box goes there (its
    centre; the size halfway to the usual one), and the counters say so."""
    frames, boxes = _scene(n=30)
    elsewhere = boxes + [0, 50, 0, 0]
    elsewhere[0] = boxes[0]  # (the first frame's box is the target's, as the detector sees it)
    checked = _checked(elsewhere)
    checked.init(frames[0], tuple(boxes[0]))
    out = [checked.update(frame)[0] for frame in frames[1:]]
    first, second = dc.CHECK_EVERY, 2 * dc.CHECK_EVERY
    # the tracker follows the patch until then
    assert rect_iou(np.array([out[first - 1]]), boxes[[first]])[0] > 0.5
    assert checked.doubts == 1 and checked.moves == 1
    moved, target = np.array(out[second - 1]), elsewhere[second]
    assert np.allclose(moved[:2] + moved[2:] / 2, target[:2] + target[2:] / 2)
    assert checked.redetections == checked.inner.redetections + 1


def test_a_followed_box_left_on_a_car_that_stopped_goes_to_the_target_driving_on():
    """The patch the Siamese box holds drives right at 4 pixels a frame, then stops at frame 12. The detector
    sees the target drive on at the same speed (the patch is a look-alike it had been crossing), as well as
    the stopped patch under the box. At the check of frame 20 the box is two sizes behind where the target
    was heading and a detection is there: the box goes to it, and the counters say so."""
    frames, boxes = _scene(n=21)
    held = boxes[12]
    for i in range(13, 21):  # the patch stops (the frames drawn again with it where it stopped)
        frames[i] = frames[0].copy()
        x, y = int(held[0]), int(held[1])
        frames[i][y : y + 20, x : x + 32] = frames[12][y : y + 20, x : x + 32]
    on = boxes.copy()
    on[13:, 0] = boxes[12, 0] + 4 * np.arange(1, 9)  # where the target drives on
    found = {0: [on[0]], 10: [on[10]], 20: [on[20], held]}
    detector = ScriptedDetector([found[i] for i in (0, 10, 20)])
    checked = dc.DetectorChecked(make_tracker("dqn"), detector, follow=True)
    checked.init(frames[0], tuple(boxes[0]))
    out = [checked.update(frame)[0] for frame in frames[1:]]
    assert rect_iou(np.array([out[18]]), held[None])[0] > 0.5  # (the Siamese box stayed with the patch)
    assert checked.switches == 1 and checked.moves == 0
    moved = np.array(out[19])
    assert np.allclose(moved[:2] + moved[2:] / 2, on[20, :2] + on[20, 2:] / 2)


def test_a_followed_box_on_the_target_is_left_alone():
    frames, boxes = _scene(n=55)
    at = [0] + [i for i in range(1, 55) if i % dc.CHECK_EVERY == 0]
    checked = dc.DetectorChecked(make_tracker("dqn"), ScriptedDetector(boxes[at]), follow=True)
    checked.init(frames[0], tuple(boxes[0]))
    for frame in frames[1:]:
        checked.update(frame)
    assert checked.followed is not None and checked.switches == 0 and checked.moves == 0


def test_a_target_the_detector_cannot_see_at_the_start_is_not_checked():
    frames, boxes = _scene(n=30)
    checked = dc.DetectorChecked(make_tracker("dqn"), ScriptedDetector(np.full((10, 4), np.nan)))
    checked.init(frames[0], tuple(boxes[0]))
    for frame in frames[1:]:
        checked.update(frame)
    assert not checked.checking and checked.detector.calls == 1


def test_a_tracker_that_cannot_be_moved_is_refused_by_name():
    with pytest.raises(ValueError, match="csrt"):
        dc.DetectorChecked(make_tracker("csrt"), ScriptedDetector([]))


def test_the_pid_through_dqn_checked_gets_the_dusk_car_back_from_the_background():
    """Closed loop, car-dusk-trees, a validation seed. About 27 s in the white car drives under a crown and
    the Siamese box slides onto the road beside it, confident; through `dqn` alone it stayed there and the
    run kept the car in view 55 % of its minute. The detector finds nothing under the box and the car near
    it when it comes out: the box goes back to the car and the camera keeps it to the end."""
    from skytrack.training.closed_loop import run_episode

    trace = run_episode("pid", "car-dusk-trees", 106, 40.0, "dqn-checked")
    times, in_view = np.array(trace.times), np.array(trace.in_view)
    assert in_view[times > 33.0].mean() > 0.9, in_view[times > 33.0].mean()


def test_the_pid_through_dqn_followed_keeps_the_red_car_when_a_red_one_drives_past():
    """Closed loop, car-turns, a validation seed. About 24 s in an oncoming red car of the target's model
    drives past it; the Siamese box grows over both and leaves with the oncoming one, a car the check finds
    under the box. Through `dqn-checked` the camera followed it and the target left the frame (45.7 % in
    view over the minute). Followed, the target's detection was heading on up the frame: the box is moved
    back to it and stays."""
    from skytrack.training.closed_loop import run_episode

    trace = run_episode("pid", "car-turns", 104, 34.0, "dqn-followed")
    times, in_view = np.array(trace.times), np.array(trace.in_view)
    assert in_view[times > 27.0].mean() > 0.9, in_view[times > 27.0].mean()


class HeldTracker:
    """A tracker whose box stays where `hold` puts it after the first frame (the Siamese box that left with
    another car), and goes where the check moves it."""

    name = "held"
    redetections = 0

    def __init__(self, hold):
        self.hold = hold

    def init(self, image, box):
        self.box = tuple(box)

    def update(self, image):
        if self.hold is not None:
            self.box, self.hold = self.hold, None
        return self.box, 1.0

    def move_to(self, box, settle=False):
        self.box = tuple(box)
        return np.array(box, float)


def _two_cars(colour, follow, checks=3, target=(30, 30, 200)):
    """The target (red unless `target`) at (40, 100) and a car of `colour` at (120, 100) on a grey road; the
    box starts on the target and is on the other car from the first frame after. The detector finds both
    cars at each check."""
    frame = np.full((240, 320, 3), 90, np.uint8)
    frame[100:120, 40:72] = target
    frame[100:120, 120:152] = colour
    red, other = (40.0, 100.0, 32.0, 20.0), (120.0, 100.0, 32.0, 20.0)
    detector = ScriptedDetector([[red, other]] * (checks + 1))
    checked = dc.DetectorChecked(HeldTracker(other), detector, follow=follow, colour=True)
    checked.init(frame, red)
    boxes = [checked.update(frame)[0] for _ in range(checks * dc.CHECK_EVERY)]
    return checked, boxes, red


@pytest.mark.parametrize("follow", [False, True])
def test_a_box_on_a_car_of_another_colour_goes_back_to_the_target(follow):
    """Followed, the box is moved at the first check, for the target is where it was heading; checked only,
    at the second (STRIKES), as for a box on the background."""
    checked, boxes, red = _two_cars((200, 30, 30), follow)
    first = dc.CHECK_EVERY if follow else dc.STRIKES * dc.CHECK_EVERY
    assert boxes[first - 2] == (120.0, 100.0, 32.0, 20.0) and boxes[first - 1] == red
    assert (checked.switches, checked.moves) == ((1, 0) if follow else (0, 1))
    assert boxes[-1] == red


def test_a_box_on_a_car_of_the_target_s_colours_is_not_moved_by_colour():
    checked, boxes, _ = _two_cars((30, 30, 200), follow=False)
    assert checked.moves == 0 and boxes[-1] == (120.0, 100.0, 32.0, 20.0)


def test_a_white_target_is_not_checked_by_colour():
    """A white car's colours are greys, which a pale road or pavement shares at dusk: the colour check is off
    for it, and the box on a blue car stays, as without the colour check (a car is under it)."""
    checked, boxes, _ = _two_cars((200, 30, 30), follow=False, target=(235, 230, 230))
    assert checked.colours is None
    assert checked.moves == 0 and boxes[-1] == (120.0, 100.0, 32.0, 20.0)


def test_the_pid_through_dqn_coloured_keeps_the_red_car_when_a_blue_one_passes_under_the_crowns():
    """Closed loop, car-turns, a development seed. About 18 s in the red target drives under a row of crowns
    as a blue car passes the other way; the Siamese box goes to the blue car, a car the check finds under the
    box, and through `dqn-followed` the camera followed it (39.8 % in view over the minute). The box's colours
    are nothing like the target's: it is moved back to the red car, and the Siamese tracker settled there."""
    from skytrack.training.closed_loop import run_episode

    trace = run_episode("pid", "car-turns", 149, 30.0, "dqn-coloured")
    times, in_view = np.array(trace.times), np.array(trace.in_view)
    assert in_view[times > 22.0].mean() > 0.9, in_view[times > 22.0].mean()


@pytest.mark.parametrize(
    "away, moved_at", [(1.5, dc.STRIKES * dc.QUICK_EVERY), (3.0, dc.QUICK_FULL_AFTER * dc.QUICK_EVERY)]
)
def test_a_quick_check_doubts_sooner_and_searches_near_the_box_first(away, moved_at):
    """`quick` looks every QUICK_EVERY frames. The box stays where the target was; the detector finds the
    target `away` box sizes off. The second look in a row with nothing under the box doubts it and searches
    within QUICK_REACH sizes: a target 1.5 sizes off is taken there; one 3 sizes off only at the fourth look,
    which searches within REACH as the check always does."""
    frame = np.zeros((240, 320, 3), np.uint8)
    box = (100.0, 100.0, 20.0, 20.0)
    car = (100.0 + away * 20.0, 100.0, 20.0, 20.0)
    checked = dc.DetectorChecked(
        HeldTracker(None), ScriptedDetector([[box]] + [[car]] * 10), quick=True, follow=True
    )
    checked.init(frame, box)
    boxes = [checked.update(frame)[0] for _ in range(moved_at)]
    assert checked.detector.calls == 1 + moved_at // dc.QUICK_EVERY
    assert boxes[-2] == box and boxes[-1] == car
    assert (checked.doubts, checked.moves, checked.switches) == (1, 1, 0)


def test_the_pid_through_dqn_quick_keeps_the_car_past_the_first_crown():
    """Closed loop, under-trees, a validation seed. About 3.3 s in the car drives under the first crown;
    through `dqn-followed`, which doubts the box only after two thirds of a second, the box was on something
    else from 9 s on (12.5 % in view over the minute). Looking every 5th frame, the check doubts the box
    sooner and finds the car near it: the camera keeps it (97.7 % over the minute)."""
    from skytrack.training.closed_loop import run_episode

    trace = run_episode("pid", "under-trees", 221, 12.0, "dqn-quick")
    times, in_view = np.array(trace.times), np.array(trace.in_view)
    assert in_view[times > 9.0].mean() > 0.9, in_view[times > 9.0].mean()


def test_the_pid_through_dqn_ground_sends_a_box_left_on_the_road_after_the_dusk_car():
    """Closed loop, car-dusk-trees, a validation seed. About 23 s in the white car, at 10 m/s, drives under a
    crown; through `dqn-quick` the Siamese box stuck to the road there, still on the ground, and the car drove
    on out of the detector's reach and of the frame (41.9 % in view over the minute). On the ground the box
    stopped dead, which no braking car does: the check sends it on where the car was heading, and the camera
    keeps the car (99.2 % over the minute)."""
    from skytrack.training.closed_loop import run_episode

    trace = run_episode("pid", "car-dusk-trees", 231, 30.0, "dqn-ground")
    times, in_view = np.array(trace.times), np.array(trace.in_view)
    assert in_view[times > 25.0].mean() > 0.9, in_view[times > 25.0].mean()
