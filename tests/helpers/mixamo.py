"""Mixamo's standard skeleton (what a character auto-rigged on mixamo.com carries, as its
FBX files name it), without the ``_End`` leaves (HeadTop_End, the toe and finger ends):
bone -> parent, written out here independently of anny's rig files."""

from __future__ import annotations


def _side(s: str) -> dict[str, str]:
    out = {f"{s}UpLeg": "Hips", f"{s}Leg": f"{s}UpLeg", f"{s}Foot": f"{s}Leg",
           f"{s}ToeBase": f"{s}Foot", f"{s}Shoulder": "Spine2", f"{s}Arm": f"{s}Shoulder",
           f"{s}ForeArm": f"{s}Arm", f"{s}Hand": f"{s}ForeArm"}
    for finger in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
        out[f"{s}Hand{finger}1"] = f"{s}Hand"
        out[f"{s}Hand{finger}2"] = f"{s}Hand{finger}1"
        out[f"{s}Hand{finger}3"] = f"{s}Hand{finger}2"
    return out


MIXAMO_PARENTS: dict[str, str | None] = {
    "Hips": None, "Spine": "Hips", "Spine1": "Spine", "Spine2": "Spine1", "Neck": "Spine2",
    "Head": "Neck", **_side("Left"), **_side("Right")}


def mixamo_parents(labels: list[str], parents: list[int]) -> dict[str, str | None]:
    """A rig's bone -> parent names with the ``mixamorig:`` prefix taken off."""
    def bare(n: str) -> str:
        return n.split(":", 1)[1] if ":" in n else n

    return {bare(n): (bare(labels[p]) if p >= 0 else None) for n, p in zip(labels, parents,
                                                                            strict=True)}
