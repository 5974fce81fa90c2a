"""A box's colour signature (agent.colour_signature): one car's colours are alike, another colour's not."""

from __future__ import annotations

import numpy as np
import pytest

from skytrack.agent.colour_signature import GREY_BINS, HUE_BINS, coloured, likeness, signature


def _frame(*cars):
    """A grey road with cars drawn on it: (x, y, BGR colour) each, 30 x 16 pixels."""
    frame = np.full((120, 160, 3), 90, np.uint8)
    for x, y, colour in cars:
        frame[y : y + 16, x : x + 30] = colour
    return frame


RED, DIM_RED, BLUE, WHITE = (30, 30, 200), (15, 15, 110), (200, 30, 30), (235, 230, 230)


def test_a_signature_is_a_histogram_of_the_inner_part_of_the_box():
    frame = _frame((20, 20, RED))
    s = signature(frame, (15, 17, 40, 22))  # the car and a margin of road: the inner part is all car
    assert s.shape == (HUE_BINS + GREY_BINS,) and s.sum() == pytest.approx(1.0)
    assert s.max() == pytest.approx(1.0)


def test_the_same_colours_are_alike_in_shade_and_other_colours_are_not():
    frame = _frame((20, 20, RED), (80, 20, DIM_RED), (20, 70, BLUE), (80, 70, WHITE))
    red, dim, blue, white = (
        signature(frame, (x, y, 30, 16)) for x, y in ((20, 20), (80, 20), (20, 70), (80, 70))
    )
    assert likeness(red, red) == pytest.approx(1.0)
    assert likeness(red, dim) > 0.9  # (the same hue, darker: under a crown's shade)
    assert likeness(red, blue) == pytest.approx(0.0)
    assert likeness(red, white) == pytest.approx(0.0)
    road = signature(frame, (0, 45, 160, 20))
    assert likeness(white, road) == pytest.approx(0.0)  # grey of another brightness


def test_a_box_off_the_image_or_not_finite_has_no_signature_and_is_like_nothing():
    frame = _frame((20, 20, RED))
    assert signature(frame, (500, 500, 30, 16)) is None
    assert signature(frame, (np.nan, 20, 30, 16)) is None
    assert likeness(None, signature(frame, (20, 20, 30, 16))) == 0.0


def test_a_red_car_is_coloured_and_a_white_or_grey_one_is_not():
    frame = _frame((20, 20, RED), (80, 20, DIM_RED), (20, 70, WHITE))
    assert coloured(signature(frame, (20, 20, 30, 16))) and coloured(signature(frame, (80, 20, 30, 16)))
    assert not coloured(signature(frame, (20, 70, 30, 16)))
    assert not coloured(signature(frame, (0, 45, 160, 20)))  # the road
    assert not coloured(None)
