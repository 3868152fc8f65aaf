"""The 52 ARKit blendshape names, in Apple's order, and the other orders and pairings they come in.

Apple documents ``ARFaceAnchor.BlendShapeLocation`` grouped as left eye, right eye, mouth and jaw,
eyebrows, cheeks, nose and tongue; :data:`ARKIT_NAMES` is that order and the order of every weight
array psfa writes. Live Link Face (Epic's iOS app) records CSV columns in a different order, with
capitalised names and nine head / eye rotation columns after the 52 shapes: :data:`LIVE_LINK_FACE_COLUMNS`.
"Left" and "Right" are the subject's own sides, as in ARKit (and as in psfa's topologies: +x is the
subject's left).
"""

from __future__ import annotations

#: The 52 ARKit blendshape names in Apple's documented order.
ARKIT_NAMES: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft",
    "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight",
    "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
    "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
    "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)
NUM_SHAPES = len(ARKIT_NAMES)
INDEX: dict[str, int] = {name: k for k, name in enumerate(ARKIT_NAMES)}

#: Column order of a Live Link Face CSV recording after ``Timecode`` and ``BlendShapeCount``: the 52
#: shapes (note JawRight before JawLeft and MouthRight before MouthLeft), then head and eye rotations.
LIVE_LINK_FACE_SHAPES: tuple[str, ...] = (
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft", "EyeSquintLeft",
    "EyeWideLeft", "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight", "EyeLookOutRight", "EyeLookUpRight",
    "EyeSquintRight", "EyeWideRight", "JawForward", "JawRight", "JawLeft", "JawOpen", "MouthClose", "MouthFunnel",
    "MouthPucker", "MouthRight", "MouthLeft", "MouthSmileLeft", "MouthSmileRight", "MouthFrownLeft",
    "MouthFrownRight", "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft", "MouthStretchRight",
    "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper", "MouthPressLeft", "MouthPressRight",
    "MouthLowerDownLeft", "MouthLowerDownRight", "MouthUpperUpLeft", "MouthUpperUpRight", "BrowDownLeft",
    "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft", "BrowOuterUpRight", "CheekPuff", "CheekSquintLeft",
    "CheekSquintRight", "NoseSneerLeft", "NoseSneerRight", "TongueOut",
)
LIVE_LINK_FACE_ROTATIONS: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll", "RightEyeYaw", "RightEyePitch",
    "RightEyeRoll",
)
LIVE_LINK_FACE_COLUMNS: tuple[str, ...] = ("Timecode", "BlendShapeCount", *LIVE_LINK_FACE_SHAPES,
                                           *LIVE_LINK_FACE_ROTATIONS)


def live_link_face_name(name: str) -> str:
    """``jawOpen`` -> ``JawOpen``."""
    return name[0].upper() + name[1:]


def mirror_name(name: str) -> str:
    """The shape on the other side (``mouthSmileLeft`` <-> ``mouthSmileRight``; centre shapes map to
    themselves; ``eyeLookIn``/``eyeLookOut`` keep their direction, toward/away from the nose)."""
    if name.endswith("Left"):
        return name[: -len("Left")] + "Right"
    if name.endswith("Right"):
        return name[: -len("Right")] + "Left"
    return name


def mirror_pairs() -> list[tuple[int, int]]:
    """``(left, right)`` index pairs of :data:`ARKIT_NAMES`, in order of the left shape."""
    return [(k, INDEX[mirror_name(n)]) for k, n in enumerate(ARKIT_NAMES) if n.endswith("Left")]


def mirror_permutation() -> list[int]:
    """``perm[k]`` is the index of the mirror shape of shape ``k`` (itself for centre shapes)."""
    return [INDEX[mirror_name(n)] for n in ARKIT_NAMES]
