"""A parts job's roles: from the options, else from the file names; a role missing or
given twice, or a file with none, is refused with invalid_parts naming it."""

from __future__ import annotations

import pytest

from api_schemas.errors import DoppelError, ErrorCode
from api_schemas.parts import Roles, assign_roles, role_of_name


def refused(names, **options) -> str:
    with pytest.raises(DoppelError) as e:
        assign_roles(names, **options)
    assert e.value.info.code == ErrorCode.invalid_parts and e.value.info.hint
    return e.value.info.message


def test_roles_from_file_names():
    assert assign_roles(["body.mp4", "head.mp4"]) == Roles("body.mp4", "head.mp4")
    r = assign_roles(["Body.MOV", "face.webm", "hand_left.mp4", "Hand.R.jpg"])
    assert (r.body, r.head, r.hands) == ("Body.MOV", "face.webm",
                                         {"left": "hand_left.mp4", "right": "Hand.R.jpg"})
    assert assign_roles(["head.mp4"]) == Roles(head="head.mp4")  # a head alone
    assert assign_roles(["body.gif", "hand.jpg"]).hands == {"left": "hand.jpg"}
    assert role_of_name("left_hand.png") == "hand_left" and role_of_name("clip.mp4") is None


def test_roles_from_the_options_win_over_names():
    r = assign_roles(["a.mp4", "b.mp4", "c.jpg", "hand_left.jpg"], body="a.mp4",
                     head="b.mp4", hands=["c.jpg"])
    # c.jpg says no side: it takes the side hand_left.jpg leaves free
    assert (r.body, r.head, r.hands) == ("a.mp4", "b.mp4",
                                         {"right": "c.jpg", "left": "hand_left.jpg"})
    r = assign_roles(["x.mp4", "y.mp4", "z.mp4"], body="x.mp4", hands=["y.mp4", "z.mp4"])
    assert r.hands == {"left": "y.mp4", "right": "z.mp4"} and r.head is None


def test_a_role_missing_or_twice_is_named():
    assert "head video is missing" in refused(["body.mp4"])
    assert "body video is missing" in refused(["head.mp4", "hand_left.mp4"])
    assert "head is given twice: head.mp4, face.mp4" in refused(["head.mp4", "face.mp4"])
    assert "body is given twice" in refused(["body.mp4", "x.mp4"], body="x.mp4")
    assert "left hand is given twice" in refused(["body.mp4", "head.mp4", "hand_l.mp4",
                                                   "left_hand.mp4"])
    assert "clip.mp4 has no role" in refused(["head.mp4", "clip.mp4"])
    assert "not among the uploaded files" in refused(["head.mp4"], body="body.mp4")
    assert "does not say which hand" in refused(["body.mp4", "hand.mp4", "hands.mp4"])
    assert "at most one left and one right" in refused(
        ["body.mp4", "a.mp4", "b.mp4", "c.mp4"], hands=["a.mp4", "b.mp4", "c.mp4"])
