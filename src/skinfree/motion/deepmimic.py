"""DeepMimic motion files (``humanoid3d_*.txt``) as a source skeleton for retargeting.

The format (Peng et al. 2018, also shipped in pybullet's ``pybullet_data/data/motions``) is JSON:
``{"Loop": "wrap" | "none", "Frames": [[dt, root xyz, root quat, chest quat, neck quat, right hip quat,
right knee angle, right ankle quat, right shoulder quat, right elbow angle, left hip ... left elbow], ...]}``,
44 numbers per frame, quaternions ``w, x, y, z``, knees and elbows one angle (radians) about their joint's z
axis, root position in metres. The skeleton is DeepMimic's ``humanoid3d`` character, a built-in table here:
y up, facing +x, its right at +z; at zero rotation it stands straight, arms hanging down.

A ``"wrap"`` clip is one cycle of a looping motion. Its last frame is meant to be the first again, moved on
by the cycle's root travel, but in the shipped clips it misses by up to 29 degrees in some joint. The reader
closes the loop: each joint's miss is spread over the cycle (the correction grows from nothing at the first
frame to the whole miss at the last), then the cycle is repeated, each repeat moved on by the cycle's
horizontal root travel, until the clip lasts at least ``min_seconds``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from skinfree.errors import SkinfreeError
from skinfree.io import read_text
from skinfree.motion.source import SourceMotion

DEEPMIMIC_JOINTS = [
    "root", "chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
    "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow",
]
DEEPMIMIC_PARENTS = [-1, 0, 1, 0, 3, 4, 1, 6, 0, 8, 9, 1, 11]
# humanoid3d's joint offsets from their parents, metres, DeepMimic's frame (y up, facing +x, right +z)
_OFFSETS = np.array([
    [0.0, 0.0, 0.0], [0.0, 0.236151, 0.0], [0.0, 0.223894, 0.0],
    [0.0, 0.0, 0.084887], [0.0, -0.421546, 0.0], [0.0, -0.40987, 0.0],
    [-0.02405, 0.2435, 0.18311], [0.0, -0.274788, 0.0],
    [0.0, 0.0, -0.084887], [0.0, -0.421546, 0.0], [0.0, -0.40987, 0.0],
    [-0.02405, 0.2435, -0.18311], [0.0, -0.274788, 0.0],
])
# bone tips of the leaf joints: the wrist (humanoid3d's fixed joint), about the crown, the toes
_TIPS = {"right_elbow": [0.0, -0.258947, 0.0], "left_elbow": [0.0, -0.258947, 0.0], "neck": [0.0, 0.2, 0.0],
         "right_ankle": [0.18, -0.05, 0.0], "left_ankle": [0.18, -0.05, 0.0]}
_HINGES = {"right_knee", "right_elbow", "left_knee", "left_elbow"}
FRAME_WIDTH = 1 + 3 + 4 * (len(DEEPMIMIC_JOINTS) - len(_HINGES)) + len(_HINGES)  # 44

# DeepMimic's frame (y up, faces +x, right +z) -> ours (z up, faces -y, left +x)
DEEPMIMIC_TO_WORLD = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

#: a looping clip is repeated until it lasts at least this long (seconds)
MIN_SECONDS = 10.0


def _load(path: Path) -> dict | None:
    try:
        doc = json.loads(read_text(path, "motion file"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return doc if isinstance(doc, dict) and "Frames" in doc else None


def is_deepmimic_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a ``.txt`` / ``.json`` file holding a JSON object with ``Frames``."""
    p = Path(path)
    if p.suffix.lower() not in (".txt", ".json") or not p.is_file():
        return False
    try:
        return _load(p) is not None
    except SkinfreeError:
        return False


def _hinge(angle: np.ndarray) -> np.ndarray:
    """(T,) radians about z -> (T, 3, 3)."""
    return Rotation.from_rotvec(np.outer(angle, [0.0, 0.0, 1.0])).as_matrix()


def _close_loop(rot: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spread each joint's miss between the last and first frame over the cycle (DeepMimic's frame).

    rot: (T, J, 3, 3) local rotations (the root's: world), pos: (T, 3) root position.
    Returns the corrected copies; their last frame equals the first, but for the horizontal root travel.
    """
    t = rot.shape[0]
    w = np.linspace(0.0, 1.0, t)
    out = rot.copy()
    for j in range(rot.shape[1]):
        miss = Rotation.from_matrix(rot[-1, j].T @ rot[0, j]).as_rotvec()
        out[:, j] = rot[:, j] @ Rotation.from_rotvec(np.outer(w, miss)).as_matrix()
    pos = pos.copy()
    pos[:, 1] += w * (pos[0, 1] - pos[-1, 1])
    return out, pos


def read_deepmimic(path: str | os.PathLike, *, min_seconds: float = MIN_SECONDS) -> SourceMotion:
    """Read a DeepMimic motion file as a :class:`SourceMotion` in our axes (metres, z up, facing -y at rest).

    A ``"wrap"`` clip has its loop closed and is repeated to last at least ``min_seconds`` (module docstring);
    a ``"none"`` clip is read as it is. One-line :class:`SkinfreeError` for anything that is not this format.
    """
    path = Path(path)
    doc = _load(path)
    if doc is None:
        raise SkinfreeError(f"{path} is not a DeepMimic motion (a JSON object with 'Frames')")
    try:
        fr = np.asarray(doc["Frames"], dtype=np.float64)
    except (TypeError, ValueError):
        raise SkinfreeError(f"{path}: 'Frames' must be rows of {FRAME_WIDTH} numbers") from None
    if fr.ndim != 2 or fr.shape[1] != FRAME_WIDTH or fr.shape[0] < 2:
        raise SkinfreeError(f"{path}: 'Frames' must be at least 2 rows of {FRAME_WIDTH} numbers "
                            f"(DeepMimic's humanoid3d), got shape {fr.shape}")
    if not np.isfinite(fr).all():
        raise SkinfreeError(f"{path} holds non-finite values")
    loop = doc.get("Loop", "none")
    if loop not in ("wrap", "none"):
        raise SkinfreeError(f"{path}: 'Loop' must be 'wrap' or 'none', got {loop!r}")
    dt = fr[:-1, 0]
    if dt.min() <= 0 or dt.max() - dt.min() > 1e-3 * dt.max():
        raise SkinfreeError(f"{path}: frames must be evenly spaced in time (durations {dt.min():g}-{dt.max():g} s)")
    fps = 1.0 / float(dt.mean())

    t, nj = fr.shape[0], len(DEEPMIMIC_JOINTS)
    rot = np.empty((t, nj, 3, 3))
    col = 4
    for j, name in enumerate(DEEPMIMIC_JOINTS):
        if name in _HINGES:
            rot[:, j] = _hinge(fr[:, col])
            col += 1
        else:
            q = fr[:, col:col + 4]
            if np.any(np.linalg.norm(q, axis=1) < 1e-6):
                raise SkinfreeError(f"{path}: joint {name!r} has a zero quaternion")
            rot[:, j] = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy: x, y, z, w
            col += 4
    pos = fr[:, 1:4].copy()

    if loop == "wrap":
        rot, pos = _close_loop(rot, pos)
        travel = pos[-1] - pos[0]
        travel[1] = 0.0
        cycle = t - 1  # the last frame is the next cycle's first
        reps = max(1, int(np.ceil(min_seconds * fps / cycle)))
        rot = np.concatenate([rot[:cycle]] * reps + [rot[:1]])
        pos = np.concatenate([pos[:cycle] + k * travel for k in range(reps)] + [pos[:1] + reps * travel])

    c = DEEPMIMIC_TO_WORLD
    rot_w = c @ rot @ c.T
    offsets = _OFFSETS @ c.T
    tr = np.broadcast_to(offsets, (rot.shape[0], nj, 3)).copy()
    tr[:, 0] = pos @ c.T
    tips = [None if n not in _TIPS else c @ np.array(_TIPS[n]) for n in DEEPMIMIC_JOINTS]
    return SourceMotion(path.stem, list(DEEPMIMIC_JOINTS), list(DEEPMIMIC_PARENTS), offsets, tips, rot_w, tr,
                        fps, source=str(path), format=f"deepmimic ({loop})")
