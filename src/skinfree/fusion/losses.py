"""Fusion losses (paper §3.3). Each returns one value per frame, (B,), so a batch of frames optimises as
independent problems (Adam is per-coordinate, so the sum over frames changes nothing for any one frame)."""

from __future__ import annotations

import torch
import warp as wp
from skinfree._warp import init_warp

_EPS = 1e-12


def edge_lengths(vertices: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """(B, E) lengths of ``edges`` (E, 2) for ``vertices`` (B, N, 3); smooth at zero length."""
    d = vertices[:, edges[:, 0]] - vertices[:, edges[:, 1]]
    return torch.sqrt((d * d).sum(-1) + _EPS)


def edge_loss(vertices: torch.Tensor, edges: torch.Tensor, rest_lengths: torch.Tensor) -> torch.Tensor:
    """L_e (eq. 5): ``mean_{ij in E} (|v_i - v_j| - |vbar_i - vbar_j|)^2``, (B,) m^2.

    Args:
        vertices: (B, N, 3) metres.
        edges: (E, 2) int64.
        rest_lengths: (E,) template edge lengths, metres.
    """
    return ((edge_lengths(vertices, edges) - rest_lengths) ** 2).mean(-1)


def displacement_loss(vertices: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """L_rv: squared L2 distance of the displacement, ``sum_i w_i |v_i - t_i|^2``, (B,) m^2.

    A sum over vertices (the squared Frobenius norm of the displacement), not a mean: with the paper's
    weights, means for L_e and L_c and this sum balance so that a visible vertex stays within about a
    millimetre of its reading while hidden ones follow the edge lengths.

    Args:
        vertices, target: (B, N, 3) metres.
        weight: (N,) or (B, N) nonnegative, all ones if omitted (all vertices); a 0/1 mask selects vertices.
    """
    sq = ((vertices - target) ** 2).sum(-1)
    if weight is None:
        return sq.sum(-1)
    return (sq * weight.to(sq.dtype)).sum(-1)


def normal_consistency_loss(normals: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """L_rn: ``mean_{ij in E} (1 - n_i . n_j)`` for unit vertex normals (B, N, 3), (B,)."""
    return (1.0 - (normals[:, edges[:, 0]] * normals[:, edges[:, 1]]).sum(-1)).mean(-1)


def normal_render_loss(rendered: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """L_r: mean L1 distance between unit rendered normals and target normals over the silhouette, (B,).

    ``L_r = (1/|S|) sum_{views, pixels in S} |nhat_p - n_p|_1`` with ``nhat_p`` the rendered (interpolated,
    re-normalised) normal and ``n_p`` the transferred normal image.

    Args:
        rendered: (B, V, 3, H, W) rendered normals (any length; normalised here).
        target: (B, V, 3, H, W) unit normals.
        mask: (V, 1, H, W) float 0/1 silhouette.
    """
    r = rendered / torch.sqrt((rendered * rendered).sum(2, keepdim=True) + _EPS)
    diff = (r - target).abs().sum(2, keepdim=True) * mask
    return diff.flatten(1).sum(-1) / mask.sum().clamp_min(1.0)


@wp.kernel
def _normal_l1_kernel(
    r: wp.array(dtype=wp.vec3),
    t: wp.array(dtype=wp.vec3),
    loss: wp.array(dtype=float),
    grad: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    x = r[i]
    inv = 1.0 / wp.sqrt(wp.dot(x, x) + 1.0e-12)
    u = x * inv
    d = u - t[i]
    loss[i] = wp.abs(d[0]) + wp.abs(d[1]) + wp.abs(d[2])
    g = wp.vec3(wp.sign(d[0]), wp.sign(d[1]), wp.sign(d[2]))
    grad[i] = (g - u * wp.dot(u, g)) * inv  # through the normalisation u = x / |x|


class _NormalL1(torch.autograd.Function):
    """One fused pass over the pixels (warp, CPU): ~5x faster than the same in torch ops."""

    @staticmethod
    def forward(ctx, rendered: torch.Tensor, target: torch.Tensor) -> torch.Tensor:  # type: ignore[override]

        init_warp()
        p, b, _ = rendered.shape
        r = rendered.detach().to(torch.float32).contiguous().view(-1, 3)
        t = target.detach().to(torch.float32).contiguous().view(-1, 3)
        loss = torch.empty(p * b)
        grad = torch.empty(p * b, 3)
        wp.launch(
            _normal_l1_kernel, dim=p * b,
            inputs=[wp.from_torch(r, dtype=wp.vec3), wp.from_torch(t, dtype=wp.vec3)],
            outputs=[wp.from_torch(loss), wp.from_torch(grad, dtype=wp.vec3)], device="cpu",
        )
        ctx.save_for_backward(grad.view(p, b, 3))
        return (loss.view(p, b).sum(0) / max(p, 1)).to(rendered.dtype)

    @staticmethod
    def backward(ctx, g: torch.Tensor):  # type: ignore[override]
        (grad,) = ctx.saved_tensors
        return (grad * (g / max(grad.shape[0], 1))[None, :, None]).to(g.dtype), None


def normal_pixel_loss(rendered: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_r on covered pixels only: :func:`normal_render_loss` for (P, B, 3) pixel lists, (B,).

    Args:
        rendered: (P, B, 3) rendered normals at the P covered pixels (any length; normalised here).
        target: (P, B, 3) unit target normals at the same pixels.
    """
    if rendered.device.type != "cpu":
        r = rendered / torch.sqrt((rendered * rendered).sum(-1, keepdim=True) + _EPS)
        return (r - target).abs().sum(-1).mean(0)
    return _NormalL1.apply(rendered, target)


def collision_loss(sdf: torch.Tensor) -> torch.Tensor:
    """L_c: ``mean_i max(0, -SDF(v_i))`` for signed distances (B, N) metres (negative inside), (B,) m."""
    return torch.relu(-sdf).mean(-1)
