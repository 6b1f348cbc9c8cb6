"""AMASS ``.npz`` motions (SMPL / SMPL-H / SMPL-X axis-angle poses) as a source skeleton for retargeting.

Only the 22 SMPL body joints are read (the first 66 pose values, SMPL order); hands and face are dropped.
No SMPL model file is needed: the rest skeleton is a built-in table of the neutral SMPL joint offsets
(approximate, average body; ``betas`` are ignored - the retargeting rescales by leg length anyway).

Axes: SMPL's body frame is y up, facing +z, its left at +x; AMASS's world is z up (the root orientation
already stands the body up). We re-express the rest skeleton in our axes (z up, facing -y) with the same
change of basis as BVH, ``C = (x, y, z) -> (x, -z, y)``: offsets ``C o``, root ``R_0 C^T``, other joints
``C R_j C^T``; world positions stay as they are. The heading is then turned about z so that the first frame
faces -y.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from skinfree.errors import SkinfreeError
from skinfree.io import load_npz
from skinfree.motion.bvh import BVH_TO_WORLD
from skinfree.motion.source import SourceMotion

SMPL_JOINTS = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
]
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]

# Neutral SMPL rest skeleton, metres, SMPL body frame (y up, facing +z, left +x), rounded to millimetres:
# row 0 is the pelvis joint's rest position, the others each joint's offset from its parent.
SMPL_OFFSETS = np.array([
    [-0.002, -0.223, 0.028],
    [0.070, -0.091, -0.007], [-0.068, -0.091, -0.004], [-0.003, 0.109, -0.027],
    [0.034, -0.375, -0.004], [-0.038, -0.383, -0.009], [0.005, 0.135, 0.001],
    [-0.014, -0.398, -0.044], [0.016, -0.398, -0.042], [0.001, 0.053, 0.025],
    [0.026, -0.056, 0.119], [-0.025, -0.048, 0.123], [-0.003, 0.214, -0.043],
    [0.079, 0.122, -0.034], [-0.082, 0.119, -0.039], [0.005, 0.065, 0.051],
    [0.091, 0.030, -0.009], [-0.096, 0.033, -0.009], [0.260, -0.013, -0.027],
    [-0.254, -0.013, -0.021], [0.249, 0.009, -0.001], [-0.255, 0.008, -0.006],
])
# bone tips of the leaf joints (hands: the SMPL hand joint; head: about the crown), same frame
_TIPS = {"left_wrist": [0.084, -0.008, -0.015], "right_wrist": [-0.085, -0.006, -0.010], "head": [0.0, 0.15, 0.0]}

#: pose widths (values per frame) whose first 66 are the SMPL body joints
POSE_WIDTHS = {66: "SMPL body", 72: "SMPL", 156: "SMPL-H", 165: "SMPL-X"}
_FPS_KEYS = ("mocap_framerate", "mocap_frame_rate")


def is_amass_npz(path: str | os.PathLike) -> bool:
    """Whether ``path`` is an ``.npz`` with AMASS keys (``poses`` (T, K) and ``trans``), read cheaply."""
    p = Path(path)
    if p.suffix.lower() != ".npz" or not p.is_file():
        return False
    try:
        with np.load(p, allow_pickle=False) as z:
            return "trans" in z.files and "poses" in z.files and "root_translation" not in z.files
    except Exception:
        return False


def read_amass(path: str | os.PathLike, *, normalise_heading: bool = True) -> SourceMotion:
    """Read an AMASS ``.npz`` as a :class:`SourceMotion` in our axes (metres, z up, first frame facing -y).

    Expects ``poses`` (T, 156) SMPL-H axis-angle radians (also 66, 72, 165: SMPL body, SMPL, SMPL-X),
    ``trans`` (T, 3) metres and ``mocap_framerate`` (or ``mocap_frame_rate``). One-line
    :class:`SkinfreeError` for anything else.
    """
    path = Path(path)
    z = load_npz(path)
    for k in ("poses", "trans"):
        if k not in z:
            raise SkinfreeError(f"{path} is not an AMASS motion (no {k!r} array)")
    fk = next((k for k in _FPS_KEYS if k in z), None)
    if fk is None:
        raise SkinfreeError(f"{path} is not an AMASS motion (no 'mocap_framerate')")
    poses = np.asarray(z["poses"], dtype=np.float64)
    trans = np.asarray(z["trans"], dtype=np.float64)
    try:
        fps = float(z[fk])
    except (TypeError, ValueError):
        raise SkinfreeError(f"{path}: {fk} must be a number, got {z[fk]!r}") from None
    if poses.ndim != 2 or poses.shape[1] not in POSE_WIDTHS:
        widths = ", ".join(f"{w} ({n})" for w, n in POSE_WIDTHS.items())
        raise SkinfreeError(f"{path}: poses must be (T, K) with K one of {widths}; got shape {poses.shape}")
    t = poses.shape[0]
    if t == 0:
        raise SkinfreeError(f"{path} has no frames")
    if trans.shape != (t, 3):
        raise SkinfreeError(f"{path}: trans must be ({t}, 3) to match poses, got {trans.shape}")
    if not (np.isfinite(poses).all() and np.isfinite(trans).all()):
        raise SkinfreeError(f"{path} holds non-finite poses or translations")
    if not (np.isfinite(fps) and fps > 0):
        raise SkinfreeError(f"{path}: {fk} must be positive, got {fps}")

    c = BVH_TO_WORLD
    nj = len(SMPL_JOINTS)
    r = Rotation.from_rotvec(poses[:, : 3 * nj].reshape(-1, 3)).as_matrix().reshape(t, nj, 3, 3)
    rot = c @ r @ c.T
    rot[:, 0] = r[:, 0] @ c.T  # the root maps the re-expressed rest frame into AMASS's world
    offsets = SMPL_OFFSETS @ c.T
    offsets[0] = 0.0
    tr = np.broadcast_to(offsets, (t, nj, 3)).copy()
    tr[:, 0] = trans + SMPL_OFFSETS[0]  # SMPL turns the body about the pelvis joint, then adds trans
    if normalise_heading:
        fwd = rot[0, 0] @ np.array([0.0, -1.0, 0.0])
        if np.hypot(fwd[0], fwd[1]) > 1e-6:
            yaw = np.arctan2(fwd[0], -fwd[1])  # heading, from -y towards +x
            h = Rotation.from_rotvec([0.0, 0.0, -yaw]).as_matrix()
            rot[:, 0] = h @ rot[:, 0]
            tr[:, 0] = tr[:, 0] @ h.T
    tips = [None if n not in _TIPS else c @ np.array(_TIPS[n]) for n in SMPL_JOINTS]
    kind = POSE_WIDTHS[poses.shape[1]]
    return SourceMotion(path.stem, list(SMPL_JOINTS), list(SMPL_PARENTS), offsets, tips, rot, tr, fps,
                        source=str(path), format=f"amass ({kind})")
