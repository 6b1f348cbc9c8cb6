"""Signed distance from garment points to posed body meshes (warp BVH on the CPU), differentiable in torch.

Posed bodies self-intersect (an arm cuts into the torso), where pseudo-normal signs are wrong on a few per cent
of points; the winding number is right there but ~5x slower. :class:`BodySDF` therefore offers three sign modes:

- ``"winding"``: winding-number sign on every query (exact, slowest);
- ``"normal"``: angle-weighted pseudo-normal sign on every query (fast, wrong near self-intersections);
- ``"cached"`` (default): winding-number sign, recomputed only for points that may have changed side. A point
  at distance ``d`` from the surface keeps its side while it moves less than ``|d|`` (the open ball of radius
  ``|d|`` holds no surface), so each point remembers where and how far it was when its winding sign was last
  computed; later queries need only an unsigned closest-point search unless the point left that ball. The result
  is identical to ``"winding"`` up to float round-off, and during fusion (steps of ~1 mm) only points near the
  body surface pay for a winding number. ``benchmarks/bench_fusion.py`` measures the three.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import numpy as np
import torch
import warp as wp

from skinfree._warp import init_warp
from skinfree.errors import SkinfreeError

SIGN_MODES = ("cached", "winding", "normal")



@contextlib.contextmanager
def _quiet_warp() -> Iterator[None]:
    """Silence warp's start-up banner and module-load lines (they would clutter CLI output)."""
    level = wp.config.log_level
    wp.config.log_level = wp.LOG_ERROR
    try:
        yield
    finally:
        wp.config.log_level = level


def _init_warp() -> None:
    init_warp()


# per-point actions of the query kernel
_SKIP, _NO_SIGN, _WINDING, _NORMAL = 0, 1, 2, 3


@wp.func
def _closest_point(mid: wp.uint64, p: wp.vec3, max_dist: float, act: int):
    """The closest-point query of action ``act``; only the signed ones pay for a sign."""
    if act == _WINDING:
        return wp.mesh_query_point_sign_winding_number(mid, p, max_dist)
    if act == _NORMAL:
        return wp.mesh_query_point_sign_normal(mid, p, max_dist)
    return wp.mesh_query_point_no_sign(mid, p, max_dist)


@wp.kernel
def _query_kernel(
    mesh_ids: wp.array(dtype=wp.uint64),
    points: wp.array(dtype=wp.vec3, ndim=2),
    action: wp.array(dtype=wp.int32, ndim=2),
    max_dist: float,
    closest: wp.array(dtype=wp.vec3, ndim=2),
    normals: wp.array(dtype=wp.vec3, ndim=2),
    sign: wp.array(dtype=float, ndim=2),
):
    b, i = wp.tid()
    act = action[b, i]
    if act == 0:
        return
    mid = mesh_ids[b]
    p = points[b, i]
    q = _closest_point(mid, p, max_dist, act)
    if q.result:
        closest[b, i] = wp.mesh_eval_position(mid, q.face, q.u, q.v)
        normals[b, i] = wp.mesh_eval_face_normal(mid, q.face)
        sign[b, i] = q.sign  # 0 from the unsigned query: keep the cached sign
    else:
        # farther than max_dist from every face: call it outside, at max_dist
        closest[b, i] = p - wp.vec3(max_dist, 0.0, 0.0)
        normals[b, i] = wp.vec3(1.0, 0.0, 0.0)
        sign[b, i] = 1.0


class BodySDF:
    """Signed distance to a batch of posed body meshes (one per frame), sign positive outside.

    Args:
        body_vertices: (B, Vb, 3) posed body vertices in metres (numpy or torch), one mesh per frame.
        body_faces: (Fb, 3) triangle indices shared by all frames.
        sign_mode: one of :data:`SIGN_MODES` (see the module docstring).
        max_dist: closest-point search radius in metres; points farther away report ``+max_dist`` (outside).
    """

    def __init__(
        self,
        body_vertices: np.ndarray | torch.Tensor,
        body_faces: np.ndarray | torch.Tensor,
        sign_mode: str = "cached",
        max_dist: float = 1.0,
    ) -> None:
        _init_warp()
        if sign_mode not in SIGN_MODES:
            raise SkinfreeError(f"unknown SDF sign mode {sign_mode!r} (known: {', '.join(SIGN_MODES)})")
        bv = _as_numpy(body_vertices, np.float32)
        if bv.ndim == 2:
            bv = bv[None]
        bf = _as_numpy(body_faces, np.int32)
        if bv.ndim != 3 or bv.shape[-1] != 3 or bv.shape[1] == 0:
            raise SkinfreeError(f"body vertices must be (B, V, 3), got {tuple(bv.shape)}")
        if bf.ndim != 2 or bf.shape[1] != 3 or len(bf) == 0:
            raise SkinfreeError(f"body faces must be (F, 3), got {tuple(bf.shape)}")
        if bf.min() < 0 or bf.max() >= bv.shape[1]:
            raise SkinfreeError("body face indices out of range")
        if not np.isfinite(bv).all():
            bad = sorted(set(np.nonzero(~np.isfinite(bv).all(axis=(1, 2)))[0].tolist()))
            raise SkinfreeError(f"posed body has non-finite vertices in frame(s) {bad}")
        self.sign_mode = sign_mode
        self.max_dist = float(max_dist)
        self.num_frames = bv.shape[0]
        self.num_body_vertices = bv.shape[1]
        indices = wp.array(bf.reshape(-1), dtype=wp.int32, device="cpu")
        self._points = [wp.array(bv[b], dtype=wp.vec3, device="cpu") for b in range(self.num_frames)]
        self._meshes = [
            wp.Mesh(points=p, indices=indices, support_winding_number=sign_mode != "normal") for p in self._points
        ]
        self._ids = wp.array([m.id for m in self._meshes], dtype=wp.uint64, device="cpu")
        self._cache: dict | None = None
        self.stats = {"queries": 0, "points": 0, "winding_points": 0, "skipped_points": 0}

    def update(self, body_vertices: np.ndarray | torch.Tensor) -> None:
        """Move the bodies (same B, Vb) and refit their BVHs; forgets cached signs."""
        bv = _as_numpy(body_vertices, np.float32)
        if bv.shape != (self.num_frames, self.num_body_vertices, 3):
            raise SkinfreeError(
                f"body vertices must be {(self.num_frames, self.num_body_vertices, 3)}, got {tuple(bv.shape)}"
            )
        for b in range(self.num_frames):
            self._points[b].assign(bv[b])
            self._meshes[b].refit()
        self._cache = None

    def query(
        self, points: torch.Tensor | np.ndarray, outside_bound_ok: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Signed distances of ``points`` (B, N, 3) metres, no gradient.

        Args:
            points: (B, N, 3) query points.
            outside_bound_ok: in ``"cached"`` mode, a point that provably stayed outside (it is still inside
                the surface-free ball around its last exact query) is not searched again: it reports the
                positive lower bound ``radius - moved`` and a zero gradient. Exact for anything that only
                looks at the inside (the collision loss ``max(0, -SDF)``), and much cheaper.

        Returns:
            sdf (B, N) metres (negative inside), closest (B, N, 3) closest body points (NaN where skipped),
            grad (B, N, 3) unit gradient of the SDF at the points (through the closest point).
        """
        p = _as_numpy(points, np.float32)
        if p.ndim != 3 or p.shape[0] != self.num_frames or p.shape[2] != 3:
            raise SkinfreeError(f"query points must be ({self.num_frames}, N, 3), got {tuple(p.shape)}")
        if not np.isfinite(p).all():
            raise SkinfreeError("SDF query points are not finite")
        c = self._cache if self.sign_mode == "cached" else None
        if c is not None and c["pos"].shape != p.shape:
            c = None
        action, moved = self._actions(p, c, outside_bound_ok)
        cl, fn, s = self._search(p, action)
        diff = p - cl
        dist = np.linalg.norm(diff, axis=-1)
        skip = action == _SKIP
        if c is not None:
            s = np.where((action == _NO_SIGN) | skip, c["sign"], s)
        if self.sign_mode == "cached":
            self._cache = c = self._remember(c, p, dist, s, skip)
        self.stats["queries"] += 1
        self.stats["points"] += p.shape[0] * p.shape[1]
        self.stats["winding_points"] += int((action == _WINDING).sum())
        self.stats["skipped_points"] += int(skip.sum())
        s = np.where(s < 0, -1.0, 1.0).astype(np.float32)
        # direction from the closest point; the face normal where the point lies on the surface
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = diff / dist[..., None]
        tiny = dist < 1e-9
        unit = np.where(tiny[..., None], fn, unit * s[..., None])
        d = s * dist
        if skip.any():
            d[skip] = (c["radius"] - moved)[skip]
            unit[skip] = 0.0
            cl[skip] = np.nan
        return (
            torch.from_numpy(d.astype(np.float32)),
            torch.from_numpy(cl.astype(np.float32)),
            torch.from_numpy(unit.astype(np.float32)),
        )

    def _actions(self, p: np.ndarray, c: dict | None, outside_bound_ok: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """(B, N) int32 what the kernel does for each point of ``p`` (B, N, 3) given the sign cache ``c``, and
        (B, N) how far each point moved since its cached search, metres (None without a cache)."""
        shape = p.shape[:2]
        if self.sign_mode == "normal":
            return np.full(shape, _NORMAL, np.int32), None
        if c is None:
            return np.full(shape, _WINDING, np.int32), None
        moved = np.linalg.norm(p - c["pos"], axis=-1)
        in_ball = moved < c["radius"]
        action = np.where(in_ball, _NO_SIGN, _WINDING).astype(np.int32)
        if outside_bound_ok:
            action[in_ball & (c["sign"] > 0)] = _SKIP
        return action, moved

    def _search(self, p: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The closest body points (B, N, 3), their face normals (B, N, 3) and signs (B, N) of the points ``p``
        (B, N, 3), each searched as its ``action`` says."""
        shape = p.shape[:2]
        wp_points = wp.array(p, dtype=wp.vec3, device="cpu")
        closest = wp.zeros(shape, dtype=wp.vec3, device="cpu")
        normals = wp.zeros(shape, dtype=wp.vec3, device="cpu")
        sign = wp.zeros(shape, dtype=float, device="cpu")
        with _quiet_warp():
            wp.launch(
                _query_kernel,
                dim=shape,
                inputs=[self._ids, wp_points, wp.array(action, dtype=wp.int32, device="cpu"), self.max_dist],
                outputs=[closest, normals, sign],
                device="cpu",
            )
        return closest.numpy(), normals.numpy(), sign.numpy()

    @staticmethod
    def _remember(c: dict | None, p: np.ndarray, dist: np.ndarray, s: np.ndarray, skip: np.ndarray) -> dict:
        """The sign cache after a query: every searched point of ``p`` now knows its side ``s``, and the ball
        of radius ``dist`` around it holds no surface."""
        if c is None:
            return {"pos": p.copy(), "radius": dist.copy(), "sign": np.where(s < 0, -1.0, 1.0)}
        hit = ~skip
        c["pos"][hit] = p[hit]
        c["radius"][hit] = dist[hit]
        c["sign"][hit] = np.where(s[hit] < 0, -1.0, 1.0)
        return c

    def __call__(self, points: torch.Tensor, outside_bound_ok: bool = False) -> torch.Tensor:
        """Differentiable signed distance (B, N) metres of ``points`` (B, N, 3) (float32 torch tensor);
        ``outside_bound_ok`` as in :meth:`query`."""
        return _SDFFunction.apply(points, self, outside_bound_ok)

    def inside(self, points: torch.Tensor | np.ndarray) -> np.ndarray:
        """(B, N) bool: points strictly inside the body (winding-number sign whatever the mode)."""
        mode, self.sign_mode = self.sign_mode, "winding"
        try:
            d, _, _ = self.query(points)
        finally:
            self.sign_mode = mode
        return (d < 0).numpy()


class _SDFFunction(torch.autograd.Function):
    @staticmethod
    def forward(  # type: ignore[override]
        ctx, points: torch.Tensor, sdf: BodySDF, outside_bound_ok: bool
    ) -> torch.Tensor:
        d, _, grad = sdf.query(points.detach(), outside_bound_ok)
        ctx.save_for_backward(grad.to(points.dtype))
        return d.to(points.dtype)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):  # type: ignore[override]
        (grad,) = ctx.saved_tensors
        return grad_out[..., None] * grad, None, None


def _as_numpy(x: np.ndarray | torch.Tensor, dtype) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.ascontiguousarray(np.asarray(x), dtype=dtype)
