"""The body frame: express garment and body vertices in the frame of the body's global rotation and translation.

The paper normalises "deformed garment and posed body vertices with the global rotation and translation
from the human pose" (implementation details), so images do not change when the whole body moves or turns.
With the body's root transform ``M = [R | t]`` (body frame -> world), a world point ``p`` maps to
``R^T (p - t)`` and back with ``R q + t``; directions (normals) use the rotation only.
"""

from __future__ import annotations

import numpy as np
import torch

from skinfree.errors import SkinfreeError


def _split(root_transform, like, n_batch_dims: int):
    """Rotation (..., 3, 3) and translation (..., 3) broadcastable against (..., N, 3) points."""
    if torch.is_tensor(like):
        m = torch.as_tensor(root_transform, device=like.device)
        m = m.to(like.dtype if like.dtype.is_floating_point else torch.float32)
        eye = torch.eye(3, dtype=m.dtype, device=m.device)
        err = (m[..., :3, :3].transpose(-1, -2) @ m[..., :3, :3] - eye).abs().amax() if m.numel() else 0.0
        finite = bool(torch.isfinite(m).all())
        err = float(err)
    else:
        m = np.asarray(root_transform, dtype=np.result_type(np.asarray(like).dtype, np.float32))
        err = float(np.abs(np.swapaxes(m[..., :3, :3], -1, -2) @ m[..., :3, :3] - np.eye(3)).max()) if m.size else 0.0
        finite = bool(np.isfinite(m).all())
    if m.shape[-2:] != (4, 4) or m.ndim - 2 != n_batch_dims:
        raise SkinfreeError(
            f"root_transform must be {'(T, 4, 4)' if n_batch_dims else '(4, 4)'} to match the vertices, "
            f"got {tuple(m.shape)}"
        )
    if not finite:
        raise SkinfreeError("root_transform holds non-finite values")
    if err > 1e-3:
        raise SkinfreeError(f"root_transform is not a rigid transform (rotation off orthonormal by {err:.2g})")
    return m[..., :3, :3], m[..., :3, 3]


def _check_points(v):
    if v.ndim not in (2, 3) or v.shape[-1] != 3:
        raise SkinfreeError(f"vertices must be (N, 3) or (T, N, 3), got {tuple(v.shape)}")
    finite = bool(torch.isfinite(v).all()) if torch.is_tensor(v) else bool(np.isfinite(v).all())
    if not finite:
        raise SkinfreeError("cannot normalise non-finite vertices (NaN or inf)")
    return v.ndim - 2


def _t(x):
    return x.transpose(-1, -2) if torch.is_tensor(x) else np.swapaxes(x, -1, -2)


def to_body_frame(vertices, root_transform):
    """World -> body frame: ``R^T (p - t)``.

    Args:
        vertices: (T, N, 3) with root_transform (T, 4, 4), or (N, 3) with (4, 4); numpy or torch.

    Returns:
        Vertices in the body frame, same shape and type.
    """
    v = vertices if torch.is_tensor(vertices) else np.asarray(vertices)
    nb = _check_points(v)
    r, t = _split(root_transform, v, nb)
    if nb:
        return (v - t[:, None, :]) @ r
    return (v - t) @ r


def from_body_frame(vertices, root_transform):
    """Body frame -> world: ``R q + t`` (the inverse of :func:`to_body_frame`)."""
    v = vertices if torch.is_tensor(vertices) else np.asarray(vertices)
    nb = _check_points(v)
    r, t = _split(root_transform, v, nb)
    if nb:
        return v @ _t(r) + t[:, None, :]
    return v @ _t(r) + t


def directions_to_body_frame(directions, root_transform):
    """Rotate directions (normals) (T, N, 3) or (N, 3) into the body frame: ``R^T d``."""
    d = directions if torch.is_tensor(directions) else np.asarray(directions)
    nb = _check_points(d)
    r, _ = _split(root_transform, d, nb)
    return d @ r


def directions_from_body_frame(directions, root_transform):
    """Rotate body-frame directions back to world: ``R d``."""
    d = directions if torch.is_tensor(directions) else np.asarray(directions)
    nb = _check_points(d)
    r, _ = _split(root_transform, d, nb)
    return d @ _t(r)
