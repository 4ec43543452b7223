"""The frame picking of the squash strip (tools/demo_strip.py): plain Python, no Blender."""

import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "tools"))

import demo_strip  # noqa: E402  (tools/ is not a package)
from demo_strip import Pick, StripError, contact_runs, pick_frames  # noqa: E402

#: The demo ball's squash keys as `make demo` bakes them (frame: largest offset, m).
BALL = {22: 0.0054, 23: 0.101, 55: 0.128, 86: 0.051, 87: 0.060, 117: 0.124, 146: 0.120,
        174: 0.080, 175: 0.035}


def test_runs_of_consecutive_frames():
    assert contact_runs([87, 22, 23, 55, 86, 23]) == [[22, 23], [55], [86, 87]]
    assert contact_runs([]) == []


def test_the_first_two_contacts_that_have_a_frame_between():
    picks = pick_frames(BALL, 1, 180)
    assert picks == [Pick(21, "before", 0), Pick(22, "between", 0), Pick(23, "deepest", 0),
                     Pick(24, "after", 0), Pick(85, "before", 1), Pick(86, "between", 1),
                     Pick(87, "deepest", 1), Pick(88, "after", 1)]


def test_between_is_in_the_middle_of_the_longer_side_of_the_deepest():
    # deepest first: the rebound side 69..73, its middle 71
    depth = {68: 0.33, 69: 0.16, 70: 0.08, 71: 0.03, 72: 0.19, 73: 0.12}
    assert [(p.frame, p.role) for p in pick_frames(depth, 1, 180, contacts=1)] == [
        (67, "before"), (68, "deepest"), (71, "between"), (74, "after")]
    # deepest last: the compression side
    depth = {10: 0.01, 11: 0.02, 12: 0.05}
    assert [p.frame for p in pick_frames(depth, 1, 180, contacts=1)] == [9, 10, 12, 13]


def test_one_frame_contacts_fill_up_with_three_tiles():
    picks = pick_frames({30: 0.1, 31: 0.2, 60: 0.15, 90: 0.1}, 1, 180)
    assert [(p.frame, p.role, p.contact) for p in picks] == [
        (29, "before", 0), (30, "between", 0), (31, "deepest", 0), (32, "after", 0),
        (59, "before", 1), (60, "deepest", 1), (61, "after", 1)]


def test_a_contact_cut_by_the_frame_range_is_skipped():
    # the first run starts on the first frame (no "before"), the last ends on the last frame
    picks = pick_frames({1: 0.1, 2: 0.2, 40: 0.1, 41: 0.3, 179: 0.1, 180: 0.2}, 1, 180)
    assert {p.contact for p in picks} == {0}
    assert [p.frame for p in picks] == [39, 40, 41, 42]


def test_ties_take_the_earlier_frame_as_deepest():
    picks = pick_frames({5: 0.2, 6: 0.2}, 1, 10, contacts=1)
    assert [(p.frame, p.role) for p in picks] == [(4, "before"), (5, "deepest"), (6, "between"),
                                                  (7, "after")]


@pytest.mark.parametrize("depth", [{}, {1: 0.1}, {10: 0.1, 11: 0.2}])
def test_nothing_to_show_is_a_typed_error(depth):
    with pytest.raises(StripError, match="no contact with a free frame"):
        pick_frames(depth, 1, 11)


def test_contacts_must_be_positive():
    with pytest.raises(StripError, match="at least 1"):
        pick_frames(BALL, 1, 180, contacts=0)


def test_the_key_pattern_is_the_extensions():
    # operators/squash/keys.py names its keys `EA 0023`; a user's `EA smile` is not a frame
    assert demo_strip.SQUASH_KEY.match("EA 0023").group(1) == "0023"
    assert demo_strip.SQUASH_KEY.match("EA smile") is None
    assert demo_strip.SQUASH_KEY.match("Basis") is None
