"""Which uploaded file of a `parts` job is the body, the head and each hand: the one rule
the API (refusing a bad upload at once) and the worker (finding its videos) both apply.

A file is given its role by the options (``body``, ``head``, ``hands``), else by its name:
``body.*``, ``head.*`` (or ``face.*``), ``hand_left.*`` / ``hand_right.*`` (also ``left_hand``,
``hand_l``, ``hand.L``, ... and plain ``hand.*`` / ``hands.*`` when only one hand is sent).
A hand named in ``options.hands`` gets its side from its name when that says it, else the
first side the other files leave free (left, then right). Allowed sets: a head alone; the body with
the head, the hands or both. Everything else is ``invalid_parts``, naming the role that is
missing or given twice, or the file that has none.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import PurePath

from api_schemas.errors import DoppelError, ErrorCode

SIDES = ("left", "right")
_NAME_ROLES = (
    (re.compile(r"^(body|full_?body)$"), "body"),
    (re.compile(r"^(head|face)$"), "head"),
    (re.compile(r"^(hand[_.\- ]?(left|l)|left[_\- ]?hand)$"), "hand_left"),
    (re.compile(r"^(hand[_.\- ]?(right|r)|right[_\- ]?hand)$"), "hand_right"),
    (re.compile(r"^hands?$"), "hand"),
)
_HINT = ("name the files body.mp4, head.mp4, hand_left.mp4, hand_right.mp4 (photos: "
         "hand_left.jpg, ...) or give options body, head and hands")


@dataclass(frozen=True)
class Roles:
    """The file name of each part (None: not sent); hands: side ("left"/"right") -> name."""

    body: str | None = None
    head: str | None = None
    hands: dict[str, str] = field(default_factory=dict)

    def names(self) -> list[str]:
        """Every file with a role."""
        return [n for n in (self.body, self.head, *self.hands.values()) if n]


def role_of_name(name: str) -> str | None:
    """"body", "head", "hand_left", "hand_right", "hand" (side unsaid) or None, from a
    file's name (its stem, case ignored)."""
    stem = PurePath(name).stem.lower()
    for pattern, role in _NAME_ROLES:
        if pattern.match(stem):
            return role
    return None


def _side_of(name: str) -> str | None:
    role = role_of_name(name)
    return role.split("_", 1)[1] if role in ("hand_left", "hand_right") else None


def _refuse(message: str) -> DoppelError:
    return DoppelError(ErrorCode.invalid_parts, message, _HINT, field="options")


def assign_roles(names: list[str], body: str | None = None, head: str | None = None,
                 hands: list[str] | tuple[str, ...] = ()) -> Roles:
    """The roles of the uploaded files `names` (in upload order) under the options' body,
    head and hands; raises `DoppelError` ``invalid_parts`` when a role is missing, given
    twice, or a file has none (see the module docstring)."""
    given: dict[str, list[str]] = {"body": [], "head": [], "hand_left": [], "hand_right": []}
    uploaded = list(names)
    dupes = sorted({n for n in uploaded if uploaded.count(n) > 1})
    if dupes:
        raise _refuse(f"{dupes[0]} is uploaded twice: each part needs its own file name")
    named: set[str] = set()
    for role, value in (("body", body), ("head", head)):
        if value:
            if value not in uploaded:
                raise _refuse(f"options.{role} names {value!r}, which is not among the "
                              f"uploaded files ({', '.join(uploaded)})")
            given[role].append(value)
            named.add(value)
    unsided: list[str] = []
    for value in hands:
        if value not in uploaded:
            raise _refuse(f"options.hands names {value!r}, which is not among the uploaded "
                          f"files ({', '.join(uploaded)})")
        if value in named:
            raise _refuse(f"{value} is given two roles in the options")
        named.add(value)
        side = _side_of(value)
        if side:
            given[f"hand_{side}"].append(value)
        else:
            unsided.append(value)
    loose_hands: list[str] = []
    for name in uploaded:
        if name in named:
            continue
        role = role_of_name(name)
        if role is None:
            raise _refuse(f"{name} has no role: its name says neither body, head nor hand, "
                          "and the options do not name it")
        if role == "hand":
            loose_hands.append(name)
        else:
            given[role].append(name)
    for value in unsided:  # a hand without a side takes the first side left free
        free = [s for s in SIDES if not given[f"hand_{s}"]]
        if not free:
            raise _refuse(f"options.hands lists {len(hands)} hands: at most one left and "
                          "one right")
        given[f"hand_{free[0]}"].append(value)
    for name in loose_hands:
        free = [s for s in SIDES if not given[f"hand_{s}"]]
        if len(loose_hands) > 1 or not free:
            raise _refuse(f"{name} does not say which hand it is: name it hand_left or "
                          "hand_right")
        given[f"hand_{free[0]}"].append(name)
    for role, files in given.items():
        if len(files) > 1:
            what = f"{role[5:]} hand" if role.startswith("hand_") else role
            raise _refuse(f"the {what} is given twice: {', '.join(files)}")
    roles = Roles(body=(given["body"] or [None])[0], head=(given["head"] or [None])[0],
                  hands={s: given[f"hand_{s}"][0] for s in SIDES if given[f"hand_{s}"]})
    if roles.body is None and roles.hands:
        raise _refuse("the body video is missing: hands are fused onto a body (send "
                      "body.mp4 too)")
    if roles.body is None and roles.head is None:
        raise _refuse("the head video is missing: a parts job needs a head video, or the "
                      "body video with head or hand close-ups")
    if roles.head is None and not roles.hands:
        raise _refuse("the head video is missing: the body alone is a monocular job; send "
                      "head.mp4 or the hand close-ups with it")
    return roles
