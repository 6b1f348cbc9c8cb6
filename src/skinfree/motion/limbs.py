"""Knee and elbow hinges: anny's hinge axes, a source limb's hinge found from its motion, and the twist between
the two.

A limb is two bones (thigh and shin, upper arm and forearm) meeting at a hinge. Its hinge axis is the axis
the lower bone turns about, relative to the upper one, as the limb bends, signed so that flexion is a
positive turn (the normal of the plane the limb bends in; the knee's is the body's left, +x, with the legs
down and the shin swinging back). The hinge fixes each bone's *twist* about its own axis, which the bone
directions alone leave free. A source limb's hinge is found as the axis of the turn between its straightest
frame and each frame that bends it further, which for a hinge joint is the same in every frame and, in each
bone's own frame, whatever the rig's zero pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from skinfree.motion.rotations import angle_deg, perpendicular, unit
from skinfree.motion.target import AnnyRest

#: frames whose limb bends less than this (degrees) define no bending plane
MIN_BEND_DEG = 20.0
#: a hinge estimated from fewer bent frames than this is not used
MIN_BENT_FRAMES = 3


@dataclass
class Limb:
    """A two-bone limb of anny: ``kind`` "knee" or "elbow", ``side`` "L"/"R", its upper and lower bones and
    the bone that ends it (foot, wrist)."""

    kind: str
    side: str
    upper: str
    lower: str
    end: str

    @property
    def label(self) -> str:
        return f"{'left' if self.side == 'L' else 'right'} {self.kind}"


LIMBS = tuple(
    Limb(kind, s, f"{up}01.{s}", f"{lo}01.{s}", f"{end}.{s}")
    for s in "LR" for kind, up, lo, end in (("knee", "upperleg", "lowerleg", "foot"),
                                            ("elbow", "upperarm", "lowerarm", "wrist"))
)


def anny_hinge(limb: Limb, anny: AnnyRest) -> np.ndarray:
    """(3,) unit hinge axis of anny's ``limb`` at rest, world: the body's left (+x) for knees; for elbows the
    axis that swings the forearm forward (-y), ``unit(upper arm x -y)`` (anny's rest elbow bends in that plane)."""
    if limb.kind == "knee":
        return np.array([1.0, 0.0, 0.0])
    i = anny.index()
    upper = anny.heads[i[limb.lower]] - anny.heads[i[limb.upper]]
    return unit(np.cross(unit(upper), [0.0, -1.0, 0.0]))


def bend(upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """(T,) degrees between upper and lower bone vectors (T, 3): 0 for a straight limb."""
    return angle_deg(unit(upper), unit(lower))


def _bent_frames(upper: np.ndarray, lower: np.ndarray) -> tuple[int, np.ndarray]:
    """The limb's straightest frame and the frames bent more than :data:`MIN_BEND_DEG` further than it."""
    ang = bend(upper, lower)
    k0 = int(np.argmin(ang))
    return k0, np.flatnonzero(ang - ang[k0] > MIN_BEND_DEG)


def _turns(g_upper: np.ndarray, g_lower: np.ndarray, k0: int, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) rotation vectors of the lower bone's turn from frame k0 to each of ``frames``, relative to the
    upper bone, in the upper bone's frame and in the lower bone's frame."""
    rel = np.swapaxes(g_upper, -1, -2) @ g_lower  # the lower joint's frame in the upper joint's
    in_upper = rel[frames] @ rel[k0].T
    in_lower = rel[k0].T @ rel[frames]
    as_rotvec = lambda r: Rotation.from_matrix(r).as_rotvec()  # noqa: E731
    return as_rotvec(in_upper), as_rotvec(in_lower)


def source_hinge(g_upper: np.ndarray, g_lower: np.ndarray, upper: np.ndarray,
                 lower: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A source limb's hinge axis in the local frames of its upper and lower joints, from its motion.

    Args:
        g_upper, g_lower: (T, 3, 3) world rotations of the two joints.
        upper, lower: (T, 3) world bone vectors (upper joint -> lower joint -> end).

    Returns (3,) unit axes (upper-local, lower-local): the turns from the straightest frame to the frames
    bent :data:`MIN_BEND_DEG` further, averaged weighted by their angle; None when fewer than
    :data:`MIN_BENT_FRAMES` frames bend that far.
    """
    k0, frames = _bent_frames(upper, lower)
    if len(frames) < MIN_BENT_FRAMES:
        return None
    in_upper, in_lower = _turns(g_upper, g_lower, k0, frames)
    return unit(in_upper.sum(0)), unit(in_lower.sum(0))


def twist_errors(g_upper: np.ndarray, g_lower: np.ndarray, upper: np.ndarray, lower: np.ndarray,
                 anny_dir: np.ndarray, anny_rot: np.ndarray, hinge: np.ndarray, bone: str) -> np.ndarray:
    """Degrees between the source limb's hinge and the hinge anny's bone carries, at the frames bent more
    than :data:`MIN_BEND_DEG` beyond the limb's straightest (both taken perpendicular to anny's bone).

    Args:
        g_upper, g_lower, upper, lower: as :func:`source_hinge` (world, our axes).
        anny_dir: (T, 3) anny's posed bone direction; anny_rot: (T, 3, 3) its world rotation from rest.
        hinge: (3,) anny's rest hinge axis; bone: ``"upper"`` or ``"lower"``, the bone measured.
    Returns (K,) degrees for the K bent frames.
    """
    k0, frames = _bent_frames(upper, lower)
    if not len(frames):
        return np.zeros(0)
    in_upper, in_lower = _turns(g_upper, g_lower, k0, frames)
    g, axes = (g_upper, in_upper) if bone == "upper" else (g_lower, in_lower)
    src = np.einsum("tab,tb->ta", g[frames], unit(axes))
    d = unit(anny_dir[frames])
    a = perpendicular(np.einsum("tab,b->ta", anny_rot[frames], hinge), d)
    return angle_deg(perpendicular(src, d), a)
