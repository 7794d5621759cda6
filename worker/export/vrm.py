"""VRM 1.0 export of an `Avatar`: ``avatar.vrm``, the rigged, textured avatar of
`worker.export.gltf.avatar_glb` (same mesh, skin, texture and "capture" animation, Y up,
facing +Z, metres) with the ``VRMC_vrm`` extension (specVersion 1.0):

- ``humanoid.humanBones``: VRM's bone names -> our joint nodes, for anny's default rig
  (`ANNY_BONES`) or anny's mixamo rig (`MIXAMO_BONES`); every bone VRM requires is mapped.
- ``meta``: name, version, authors and the licence fields (VRM Public License 1.0, the
  most restrictive choices: only the author may perform as the avatar, personal
  non-profit use, no redistribution or modification), since the avatar is a real person's
  likeness; change them with the person's consent.
- ``lookAt``: the eyes' midpoint relative to the head (anny's eye bones at the avatar's
  phenotype), type "bone" when the rig has eye bones, else "expression"; VRM's usual
  range maps (90 degrees in, 10 degrees of eye turn out).
- ``expressions``: for an avatar with facial actions (a parts job's face: morph targets
  named as anny's ARKit-style actions), VRM's presets made of them (`VRM_PRESETS`: ``aa``
  from ``jawOpen``, ``blink`` from both ``eyeBlink*``, ``happy`` from the smiles, ...) and
  every action as a custom expression of its own name; empty for an avatar without.
  `vrm_glb(..., expressions=...)` takes other preset objects instead.

Rest pose: VRM 1.0's T-pose (`worker.body.tpose.t_posed`: arms, hands and fingers along
X, palms down, legs straight, feet ahead, soles at Y = 0), the mesh baked there and the
inverse bind matrices with it; the "capture" animation keeps the captured bone poses, so
it plays the captured surface again (but where skins blend across bones that turned at
rest: `worker.body.tpose`). The .glb and FBX keep anny's A-pose rest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from worker.body.avatar import Avatar
from worker.body.mixamo import PREFIX
from worker.body.tpose import t_posed
from worker.export import gltf

LICENSE_URL = "https://vrm.dev/licenses/1.0/"
_FINGERS = {"Thumb": ("Metacarpal", "Proximal", "Distal")} | {
    f: ("Proximal", "Intermediate", "Distal") for f in ("Index", "Middle", "Ring", "Little")}
_ANNY_FINGER = {"Thumb": 1, "Index": 2, "Middle": 3, "Ring": 4, "Little": 5}
_MIXAMO_FINGER = {"Thumb": "Thumb", "Index": "Index", "Middle": "Middle", "Ring": "Ring",
                  "Little": "Pinky"}


def _sided(pairs: dict[str, str], left: str, right: str) -> dict[str, str]:
    out = {}
    for vrm, ours in pairs.items():
        out["left" + vrm] = ours.format(s=left)
        out["right" + vrm] = ours.format(s=right)
    return out


# VRM humanoid bone -> anny default rig bone (anny's .L is the model's left, as VRM's)
ANNY_BONES: dict[str, str] = {
    "hips": "root", "spine": "spine04", "chest": "spine02", "upperChest": "spine01",
    "neck": "neck01", "head": "head", "leftEye": "eye.L", "rightEye": "eye.R",
} | _sided({
    "UpperLeg": "upperleg01.{s}", "LowerLeg": "lowerleg01.{s}", "Foot": "foot.{s}",
    "Shoulder": "clavicle.{s}", "UpperArm": "upperarm01.{s}", "LowerArm": "lowerarm01.{s}",
    "Hand": "wrist.{s}",
} | {f + p: f"finger{_ANNY_FINGER[f]}-{i + 1}.{{s}}"
     for f, ps in _FINGERS.items() for i, p in enumerate(ps)}, "L", "R")

# VRM humanoid bone -> anny mixamo rig bone
MIXAMO_BONES: dict[str, str] = {k: PREFIX + v for k, v in ({
    "hips": "Hips", "spine": "Spine", "chest": "Spine1", "upperChest": "Spine2",
    "neck": "Neck", "head": "Head",
} | _sided({
    "UpperLeg": "{s}UpLeg", "LowerLeg": "{s}Leg", "Foot": "{s}Foot", "Toes": "{s}ToeBase",
    "Shoulder": "{s}Shoulder", "UpperArm": "{s}Arm", "LowerArm": "{s}ForeArm",
    "Hand": "{s}Hand",
} | {f + p: f"{{s}}Hand{_MIXAMO_FINGER[f]}{i + 1}"
     for f, ps in _FINGERS.items() for i, p in enumerate(ps)}, "Left", "Right")).items()}

REQUIRED = ("hips", "spine", "head", "leftUpperArm", "leftLowerArm", "leftHand",
            "rightUpperArm", "rightLowerArm", "rightHand", "leftUpperLeg", "leftLowerLeg",
            "leftFoot", "rightUpperLeg", "rightLowerLeg", "rightFoot")


def human_bones(labels: list[str]) -> dict[str, int]:
    """VRM humanoid bone -> index into `labels` for the rig those labels are (anny's
    default or mixamo); raises ValueError when a bone VRM requires is missing."""
    table = MIXAMO_BONES if labels and labels[0].startswith(PREFIX) else ANNY_BONES
    index = {n: i for i, n in enumerate(labels)}
    out = {vrm: index[ours] for vrm, ours in table.items() if ours in index}
    missing = [b for b in REQUIRED if b not in out]
    if missing:
        raise ValueError(f"the skeleton lacks VRM's required bones {missing}")
    return out


def _eyes_from_head(avatar: Avatar) -> np.ndarray:
    """(3,) glTF frame, metres: the eyes' midpoint minus the head bone's head at rest, from
    anny's default rig at the avatar's phenotype (the mixamo rig has no eye bones)."""
    from worker.body.model import model

    m = model()
    labels = list(m.bone_labels)
    with torch.no_grad():
        ph = torch.as_tensor(np.asarray(avatar.phenotype, np.float32))[None]
        rest = m(pose_parameters=torch.eye(4).repeat(1, len(labels), 1, 1),
                 phenotype_kwargs=ph)["rest_bone_poses"][0].double().numpy()
    heads = gltf.points_to_gltf(rest[:, :3, 3])
    eyes = 0.5 * (heads[labels.index("eye.L")] + heads[labels.index("eye.R")])
    return eyes - heads[labels.index("head")]


# VRM 1.0's preset expressions made of anny's facial actions (ARKit's names): action ->
# weight. The visemes follow the usual ARKit-to-VRM recipes (an open jaw for "aa", the lips
# pushed forward for "ou", stretched for "ee"); "neutral" and the look presets are left out
# (the rest face is neutral, the eyes turn by bone).
VRM_PRESETS: dict[str, dict[str, float]] = {
    "aa": {"jawOpen": 1.0},
    "ih": {"mouthSmileLeft": 0.5, "mouthSmileRight": 0.5, "jawOpen": 0.2},
    "ou": {"mouthPucker": 1.0, "jawOpen": 0.2},
    "ee": {"mouthStretchLeft": 1.0, "mouthStretchRight": 1.0},
    "oh": {"mouthFunnel": 1.0, "jawOpen": 0.4},
    "happy": {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0, "cheekSquintLeft": 0.5,
              "cheekSquintRight": 0.5},
    "angry": {"browDownLeft": 1.0, "browDownRight": 1.0, "mouthPressLeft": 0.5,
              "mouthPressRight": 0.5, "noseSneerLeft": 0.4, "noseSneerRight": 0.4},
    "sad": {"mouthFrownLeft": 1.0, "mouthFrownRight": 1.0, "browInnerUp": 0.7},
    "relaxed": {"mouthSmileLeft": 0.4, "mouthSmileRight": 0.4, "eyeSquintLeft": 0.3,
                "eyeSquintRight": 0.3},
    "surprised": {"browInnerUp": 1.0, "browOuterUpLeft": 1.0, "browOuterUpRight": 1.0,
                  "eyeWideLeft": 1.0, "eyeWideRight": 1.0, "jawOpen": 0.4},
    "blink": {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0},
    "blinkLeft": {"eyeBlinkLeft": 1.0},
    "blinkRight": {"eyeBlinkRight": 1.0},
}


def face_expressions(names: list[str], mesh_node: int) -> dict[str, dict]:
    """VRM ``expressions`` ({"preset": ..., "custom": ...}) over a mesh node whose morph
    target k is the facial action names[k]: the presets of `VRM_PRESETS` whose actions
    the mesh has (each bind at its weight), and every action as a custom expression."""
    index = {n: k for k, n in enumerate(names)}

    def expression(binds: dict[str, float]) -> dict:
        return {"morphTargetBinds": [{"node": mesh_node, "index": index[n], "weight": w}
                                     for n, w in binds.items()],
                "isBinary": False, "overrideBlink": "none", "overrideLookAt": "none",
                "overrideMouth": "none"}

    preset = {p: expression({n: w for n, w in b.items() if n in index})
              for p, b in VRM_PRESETS.items() if any(n in index for n in b)}
    custom = {n: expression({n: 1.0}) for n in names}  # no action is named as a preset
    return {"preset": preset, "custom": custom}


def vrmc_vrm(avatar: Avatar, joint_nodes: list[int], name: str = "Doppel avatar",
             version: str = "1", expressions: dict[str, dict] | None = None) -> dict:
    """The ``VRMC_vrm`` extension object for an avatar whose joint j is node
    joint_nodes[j] (see the module docstring)."""
    bones = human_bones(list(avatar.bone_labels))
    has_eyes = "leftEye" in bones and "rightEye" in bones
    rng = {"inputMaxValue": 90.0, "outputScale": 10.0}
    return {
        "specVersion": "1.0",
        "meta": {
            "name": name, "version": version, "authors": ["Doppel"],
            "copyrightInformation": "The likeness of the person filmed.",
            "licenseUrl": LICENSE_URL, "avatarPermission": "onlyAuthor",
            "allowExcessivelyViolentUsage": False, "allowExcessivelySexualUsage": False,
            "commercialUsage": "personalNonProfit", "allowPoliticalOrReligiousUsage": False,
            "allowAntisocialOrHateUsage": False, "creditNotation": "required",
            "allowRedistribution": False, "modification": "prohibited",
        },
        "humanoid": {"humanBones": {k: {"node": joint_nodes[i]} for k, i in bones.items()}},
        "lookAt": {
            "type": "bone" if has_eyes else "expression",
            "offsetFromHeadBone": [float(x) for x in _eyes_from_head(avatar)],
            "rangeMapHorizontalInner": rng, "rangeMapHorizontalOuter": rng,
            "rangeMapVerticalDown": rng, "rangeMapVerticalUp": rng,
        },
        "expressions": _expressions(avatar, joint_nodes, expressions),
    }


def _expressions(avatar: Avatar, joint_nodes: list[int],
                 given: dict[str, dict] | None) -> dict:
    if given is not None:
        return {"preset": dict(given), "custom": {}}
    if avatar.expressions is None:
        return {"preset": {}, "custom": {}}
    # `gltf.add_avatar` writes the mesh node just before the joints
    return face_expressions(list(avatar.expressions.names), joint_nodes[0] - 1)


def vrm_glb(avatar: Avatar, name: str = "Doppel avatar", version: str = "1",
            expressions: dict[str, dict] | None = None) -> bytes:
    """The avatar as VRM 1.0 (.vrm, a .glb) bytes, at rest in the T-pose."""
    rested = t_posed(avatar, human_bones(list(avatar.bone_labels)))

    def extend(b: gltf.GlbBuilder, joint_nodes: list[int]) -> None:
        b.doc["extensionsUsed"] = [*b.doc.get("extensionsUsed", []), "VRMC_vrm"]
        b.doc.setdefault("extensions", {})["VRMC_vrm"] = vrmc_vrm(
            rested, joint_nodes, name, version, expressions)

    return gltf.avatar_glb(rested, "avatar", extend=extend)


def write_vrm(avatar: Avatar, path: str | Path, **kwargs) -> Path:
    """Write `vrm_glb` to path (keyword arguments as `vrm_glb`); returns the path."""
    path = Path(path)
    path.write_bytes(vrm_glb(avatar, **kwargs))
    return path
