"""Arm clearance of a retargeted clip: turn an arm at the shoulder where its forearm or hand would press into
the hips or trunk.

Mocap arms swing past the hips; on anny's proportions the forearm then lies against the hip (1 mm gap in
CMU 131_01 walking) and any cloth between them is crushed and tears in the simulator. The fix is the least
turn at the shoulder, per frame, that opens a gap of ``clearance``, smoothed over time so the arm
does not jerk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d, maximum_filter1d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from skinfree.geometry.mesh import vertex_normals

_FOREARM = ("lowerarm", "wrist", "metacarpal", "finger")
_TRUNK = ("root", "pelvis", "spine", "upperleg01", "upperleg02", "breast")


@dataclass
class ArmClearance:
    """What :func:`clear_arms` did: per side {"L", "R"} the smallest forearm-trunk gap before and after (mm),
    the largest added turn (degrees) and the number of frames changed; the gap it aimed for (mm) and its
    turn limit (degrees)."""

    gap_before_mm: dict[str, float]
    gap_after_mm: dict[str, float]
    max_turn_deg: dict[str, float]
    frames_changed: dict[str, int]
    target_mm: float = 20.0
    limit_deg: float = 40.0


def _masks(body, side: str) -> tuple[np.ndarray, np.ndarray]:
    names = body.bone_names
    dom = body.skinning_weights.argmax(1).cpu().numpy()
    fore = np.array([any(k in names[b] for k in _FOREARM) and names[b].endswith("." + side) for b in dom])
    trunk = np.array([any(k in names[b] for k in _TRUNK) for b in dom])
    return fore, trunk


def _gaps(verts: np.ndarray, fore: np.ndarray, trunk: np.ndarray) -> np.ndarray:
    """(T,) smallest distance, metres, from forearm/hand vertices to trunk vertices per frame."""
    return np.array([cKDTree(v[trunk]).query(v[fore])[0].min() for v in verts])


def _posed(body, poses: np.ndarray, trans: np.ndarray, chunk: int = 64) -> np.ndarray:
    out = []
    with torch.no_grad():
        for i in range(0, len(poses), chunk):
            o = body.forward(torch.as_tensor(poses[i : i + chunk], dtype=torch.float32),
                             torch.as_tensor(trans[i : i + chunk], dtype=torch.float32))
            out.append(o.vertices.cpu().numpy())
    return np.concatenate(out)


def _turn(poses: np.ndarray, bone: int, rotvec: np.ndarray) -> np.ndarray:
    """``poses`` with (T, 3) ``rotvec`` (local-ref axes) composed onto bone ``bone``."""
    p = poses.copy()
    p[:, bone] = (Rotation.from_rotvec(rotvec) * Rotation.from_rotvec(poses[:, bone])).as_rotvec()
    return p


def _push_axes(body, poses, trans, bone: int, fore, trunk) -> np.ndarray:
    """(T, 3) unit axes, in the bone's local-ref frame, of the turn at the shoulder that moves the forearm
    point nearest the trunk straight out along the trunk's surface normal there."""
    faces = body.faces.cpu().numpy()
    with torch.no_grad():
        out = body.forward(torch.as_tensor(poses, dtype=torch.float32), torch.as_tensor(trans, dtype=torch.float32))
        rest = body.forward(torch.zeros(1, *poses.shape[1:]))
    verts = out.vertices.cpu().numpy()
    bt, bt0 = out.bone_transforms.cpu().numpy().astype(np.float64), rest.bone_transforms[0].cpu().numpy()
    parent = int(body.bone_parents[bone])
    axes = np.zeros((len(poses), 3))
    ti, fi = np.flatnonzero(trunk), np.flatnonzero(fore)
    for t, v in enumerate(verts):
        d, j = cKDTree(v[ti]).query(v[fi])
        k = int(d.argmin())
        p, q = v[fi[k]], ti[j[k]]
        n = vertex_normals(v, faces)[q]
        r = p - bt[t, bone, :3, 3]
        a = np.cross(r, n)
        a /= np.linalg.norm(a) + 1e-12
        dp = bt[t, parent, :3, :3] @ bt0[parent, :3, :3].T  # parent's rotation from rest, world axes
        axes[t] = dp.T @ a
    return axes


def clear_arms(
    body,
    poses: np.ndarray,
    trans: np.ndarray,
    clearance: float = 0.02,
    max_deg: float = 40.0,
    iterations: int = 7,
    rounds: int = 3,
) -> tuple[np.ndarray, ArmClearance]:
    """Turn each upper arm just enough that its forearm and hand keep ``clearance`` metres from the trunk
    (about the shoulder, moving the nearest forearm point out along the trunk's surface normal).

    Args:
        body: the anny :class:`~skinfree.body.BodyModel` the clip drives.
        poses: (T, J, 3) axis-angle, the body's local-ref parameterisation.
        trans: (T, 3) root translation, metres.
        clearance: gap to open, metres.
        max_deg: the largest turn added at any frame, degrees.

    Returns:
        the new (T, J, 3) poses and an :class:`ArmClearance` summary.
    """
    poses = np.asarray(poses, np.float64)
    verts = _posed(body, poses, trans)
    report = ArmClearance({}, {}, {}, {}, target_mm=1000.0 * clearance, limit_deg=max_deg)
    for side in ("L", "R"):
        bone = f"upperarm01.{side}"
        if bone not in body.bone_names:
            continue
        b = body.bone_index(bone)
        fore, trunk = _masks(body, side)
        if not fore.any() or not trunk.any():
            continue
        gap = _gaps(verts, fore, trunk)
        report.gap_before_mm[side] = float(1000 * gap.min())
        total = np.zeros(len(poses))
        for _ in range(rounds):  # smoothing spreads and blurs each round's turns: go again where still short
            need = np.flatnonzero(gap < clearance)
            if not len(need) or total.max() >= np.radians(max_deg):
                break
            axes = _push_axes(body, poses[need], trans[need], b, fore, trunk)
            # bisection per frame on the turn that opens the gap
            lo, hi = np.zeros(len(need)), np.full(len(need), np.radians(max_deg) - total[need])
            for _ in range(iterations):
                mid = 0.5 * (lo + hi)
                trial = _turn(poses[need], b, axes * mid[:, None])
                ok = _gaps(_posed(body, trial, trans[need]), fore, trunk) >= clearance
                hi = np.where(ok, mid, hi)
                lo = np.where(ok, lo, mid)
            angle = np.zeros(len(poses))
            angle[need] = hi
            # each frame's axis carried to its neighbours, the turn held a few frames either side and
            # smoothed: no jerk of the arm
            full_axes = axes[np.abs(np.arange(len(poses))[:, None] - need[None]).argmin(1)]
            angle = gaussian_filter1d(maximum_filter1d(angle, size=7), sigma=2.0)
            poses = _turn(poses, b, gaussian_filter1d(full_axes * angle[:, None], sigma=2.0, axis=0))
            total += angle
            verts = _posed(body, poses, trans)
            gap = _gaps(verts, fore, trunk)
        angle = total
        report.gap_after_mm[side] = float(1000 * _gaps(verts, fore, trunk).min())
        report.max_turn_deg[side] = float(np.degrees(angle.max()))
        report.frames_changed[side] = int((angle > np.radians(0.1)).sum())
    return poses, report
