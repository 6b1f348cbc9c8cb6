"""Linear blend skinning of a garment by its nearest body vertex (the TailorNet / Santesteban recipe).

Canonical space. Our garment templates live on the body posed with all-zero pose parameters (anny's
A-pose). anny's own skinning starts from a different internal rest mesh (``T_c = W_c P_c^-1`` with the
internal rest bone poses ``P_c``; at zero pose the vertices are up to ~5.5 cm away from that mesh). We take
the zero pose as the canonical pose instead and skin with

    ``T_j(t) = W_j(t) W_j(0)^-1``        (W: the posed bone transforms ``BodyOutput.bone_transforms``),

so that the zero pose maps the template onto itself exactly. Measured on the tiny dataset: LBS of anny's
internal rest mesh with ``W P^-1`` reproduces anny's posed vertices to 3e-7 m (anny is plain LBS); LBS of
the *zero-pose* body with ``W(t) W(0)^-1`` differs from anny's posed vertices by 5 um on average and 0.9 mm
at worst (blending does not commute with the change of rest pose) — negligible against cloth errors.
"""

from __future__ import annotations

import numpy as np
import roma
import torch
from scipy.spatial import cKDTree

from skinfree.errors import SkinfreeError


def nearest_body_vertices(garment_vertices: np.ndarray, body_vertices: np.ndarray) -> np.ndarray:
    """(N,) int64 index of the nearest body vertex for each garment vertex (both (·, 3), same pose)."""
    g = np.asarray(garment_vertices, np.float64)
    b = np.asarray(body_vertices, np.float64)
    if g.ndim != 2 or g.shape[1] != 3 or b.ndim != 2 or b.shape[1] != 3:
        raise SkinfreeError(f"nearest_body_vertices needs (N, 3) and (V, 3), got {g.shape} and {b.shape}")
    return cKDTree(b).query(g)[1].astype(np.int64)


def nearest_skinning_weights(
    garment_vertices: np.ndarray, body_rest_vertices: np.ndarray, body_weights: np.ndarray | torch.Tensor
) -> np.ndarray:
    """Skinning weights of each garment vertex copied from its nearest rest-pose body vertex.

    Args:
        garment_vertices: (N, 3) template vertices, metres, at the body's canonical (zero) pose.
        body_rest_vertices: (V, 3) body vertices at that pose.
        body_weights: (V, J) body skinning weights (rows sum to 1).

    Returns:
        (N, J) float32 weights, rows summing to 1.
    """
    w = body_weights.numpy() if torch.is_tensor(body_weights) else np.asarray(body_weights)
    idx = nearest_body_vertices(garment_vertices, body_rest_vertices)
    return np.ascontiguousarray(w[idx], dtype=np.float32)


def skinning_transforms(bone_transforms: torch.Tensor, rest_bone_transforms: torch.Tensor) -> torch.Tensor:
    """Per-bone skinning transforms ``W_j(t) W_j(0)^-1``.

    Args:
        bone_transforms: (T, J, 4, 4) posed bone transforms ``W(t)`` (world).
        rest_bone_transforms: (J, 4, 4) the same bones at the canonical (zero) pose, ``W(0)``.

    Returns:
        (T, J, 4, 4) float32 transforms taking canonical points to posed points.
    """
    w = torch.as_tensor(bone_transforms, dtype=torch.float64)
    r = torch.as_tensor(rest_bone_transforms, dtype=torch.float64)
    if w.ndim != 4 or w.shape[-2:] != (4, 4) or r.shape != w.shape[1:]:
        raise SkinfreeError(
            f"bone transforms must be (T, J, 4, 4) and (J, 4, 4), got {tuple(w.shape)} and {tuple(r.shape)}"
        )
    # rest transforms are rigid, so invert them in closed form (float64: no drift when chained)
    rinv = torch.zeros_like(r)
    rt = r[:, :3, :3].transpose(-1, -2)
    rinv[:, :3, :3] = rt
    rinv[:, :3, 3] = -(rt @ r[:, :3, 3:])[..., 0]
    rinv[:, 3, 3] = 1.0
    return (w @ rinv).float()


def blend_transforms(weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Per-vertex blended affine transforms ``M_i(t) = sum_j w_ij T_j(t)``.

    Args:
        weights: (N, J) skinning weights.
        transforms: (T, J, 4, 4) skinning transforms.

    Returns:
        (T, N, 3, 4) the top 3x4 block of each blended transform.
    """
    w = torch.as_tensor(weights, dtype=transforms.dtype, device=transforms.device)
    if w.ndim != 2 or w.shape[1] != transforms.shape[1]:
        raise SkinfreeError(
            f"weights (N, J) must match the transforms' J={transforms.shape[1]}, got {tuple(w.shape)}"
        )
    t, j = transforms.shape[:2]
    flat = transforms[:, :, :3, :].permute(1, 0, 2, 3).reshape(j, t * 12)
    return (w @ flat).reshape(-1, t, 3, 4).permute(1, 0, 2, 3)


def _points(vertices: torch.Tensor, t: int) -> torch.Tensor:
    v = torch.as_tensor(vertices, dtype=torch.float32)
    if v.ndim == 2:
        v = v.expand(t, -1, -1)
    if v.ndim != 3 or v.shape[0] != t or v.shape[-1] != 3:
        raise SkinfreeError(f"vertices must be (N, 3) or ({t}, N, 3), got {tuple(v.shape)}")
    return v


def lbs(vertices: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning ``x_i(t) = M_i(t) [v_i; 1]``.

    Args:
        vertices: (N, 3) or (T, N, 3) canonical positions, metres.
        weights: (N, J) skinning weights.
        transforms: (T, J, 4, 4) skinning transforms (:func:`skinning_transforms`).

    Returns:
        (T, N, 3) posed positions (differentiable in ``vertices``).
    """
    m = blend_transforms(weights, transforms)
    v = _points(vertices, transforms.shape[0]).to(m.dtype)
    return torch.einsum("tnij,tnj->tni", m[..., :3], v) + m[..., 3]


def inverse_lbs(posed: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Undo :func:`lbs`: ``v_i = A_i^-1 (x_i - b_i)`` with ``M_i = [A_i | b_i]`` (A_i is not a rotation).

    Args:
        posed: (T, N, 3) posed positions, metres.
        weights: (N, J) skinning weights.
        transforms: (T, J, 4, 4) skinning transforms.

    Returns:
        (T, N, 3) canonical positions.
    """
    m = blend_transforms(weights, transforms).double()
    x = _points(posed, transforms.shape[0]).double()
    a = m[..., :3]
    det = torch.linalg.det(a)
    if (det.abs() < 1e-6).any():  # blending opposite rotations can collapse a transform
        raise SkinfreeError("inverse LBS: a blended skinning transform is singular (|det| < 1e-6)")
    return torch.linalg.solve(a, (x - m[..., 3])[..., None])[..., 0].float()


def garment_bones(weights: np.ndarray, parents: list[int] | None, min_weight: float = 1e-4) -> np.ndarray:
    """Bones that move the garment, with their ancestors (except the root): the pose features to use.

    Args:
        weights: (N, J) garment skinning weights.
        parents: parent index of each bone (-1 or itself for the root); None to skip the ancestor closure.
        min_weight: a bone counts if some garment vertex has at least this weight on it.

    Returns:
        (K,) sorted int64 bone indices, never containing bone 0 (the root carries the global rigid motion,
        which every baseline factors out).
    """
    used = set(np.nonzero(np.asarray(weights).max(0) >= min_weight)[0].tolist())
    if parents is not None:
        for j in list(used):
            p = parents[j]
            while p is not None and p >= 0 and p != j and p not in used:
                used.add(p)
                j, p = p, parents[p]
    used.discard(0)
    if not used:
        raise SkinfreeError("no bone other than the root moves this garment; cannot build pose features")
    return np.array(sorted(used), dtype=np.int64)


def pose_features(poses: torch.Tensor | np.ndarray, bones: np.ndarray) -> torch.Tensor:
    """Rotation-6D features (the first two columns of each rotation matrix) of the chosen bones.

    Args:
        poses: (T, J, 3) axis-angle pose parameters (radians).
        bones: (K,) bone indices (:func:`garment_bones`).

    Returns:
        (T, 6K) float32 features; zero pose gives ``[1, 0, 0, 0, 1, 0]`` per bone.
    """
    p = torch.as_tensor(np.asarray(poses) if not torch.is_tensor(poses) else poses, dtype=torch.float32)
    if p.ndim != 3 or p.shape[-1] != 3:
        raise SkinfreeError(f"poses must be (T, J, 3) axis-angle, got {tuple(p.shape)}")
    r = roma.rotvec_to_rotmat(p[:, torch.as_tensor(bones, dtype=torch.long)])  # (T, K, 3, 3)
    return r[..., :2].transpose(-1, -2).reshape(p.shape[0], -1).contiguous()
