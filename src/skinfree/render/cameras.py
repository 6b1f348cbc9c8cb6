"""Pinhole cameras for the fixed front and back views (paper §3.1).

Conventions: world is the normalised body frame (z-up, metres, the body faces -y, its left is +x).
Camera frame is OpenCV-like: x right, y down, z forward (depth). Pixel (row i, column j) has its centre at
image coordinates (u, v) = (j + 0.5, i + 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from skinfree.errors import SkinfreeError

# The images every stage renders unless told otherwise (a run records its own in RUN/dataset.json): square
# image side in pixels (``render.image_size``), full field of view in degrees, and the fraction of the image
# left free around the garment.
IMAGE_SIZE = 64
FOV_DEG = 30.0
MARGIN = 0.05

# Rows are the camera's x (right), y (down), z (forward) axes written in world coordinates.
_FRONT_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # on -y looking +y
_BACK_AXES = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])  # on +y looking -y


@dataclass
class Camera:
    """A perspective camera with known matrices.

    Attributes:
        K: (3, 3) float64 intrinsics in pixels (``fx, fy`` focal lengths, ``cx, cy`` principal point).
        world_to_cam: (4, 4) float64 rigid transform from world (metres) to camera coordinates.
        height: image rows H.
        width: image columns W.
        name: view name, e.g. ``"front"``.
    """

    K: np.ndarray
    world_to_cam: np.ndarray
    height: int
    width: int
    name: str

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.world_to_cam = np.asarray(self.world_to_cam, dtype=np.float64).reshape(4, 4)
        self.height, self.width = int(self.height), int(self.width)
        if self.height <= 0 or self.width <= 0:
            raise SkinfreeError(f"camera {self.name!r}: image size must be positive, got {self.height}x{self.width}")
        if not (np.isfinite(self.K).all() and np.isfinite(self.world_to_cam).all()):
            raise SkinfreeError(f"camera {self.name!r} has non-finite matrices")

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) world-to-camera rotation."""
        return self.world_to_cam[:3, :3]

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates (metres)."""
        return -self.rotation.T @ self.world_to_cam[:3, 3]

    def project(self, points: np.ndarray | torch.Tensor) -> tuple[Any, Any]:
        """Project world points.

        Args:
            points: (..., 3) world positions in metres (numpy or torch; computed in float64).

        Returns:
            pixels: (..., 2) image coordinates (u = column, v = row; pixel centres at +0.5).
            depth: (...) camera-space depth z in metres (positive in front of the camera).
        """
        if torch.is_tensor(points):
            p = points.to(torch.float64)
            m = torch.as_tensor(self.world_to_cam, dtype=torch.float64, device=p.device)
            k = torch.as_tensor(self.K, dtype=torch.float64, device=p.device)
        else:
            p = np.asarray(points, dtype=np.float64)
            m, k = self.world_to_cam, self.K
        if p.shape[-1] != 3:
            raise SkinfreeError(f"points must be (..., 3), got {tuple(p.shape)}")
        pc = p @ m[:3, :3].T + m[:3, 3]
        z = pc[..., 2]
        x = pc[..., 0] / z
        y = pc[..., 1] / z
        u = k[0, 0] * x + k[0, 1] * y + k[0, 2]
        v = k[1, 1] * y + k[1, 2]
        pix = torch.stack([u, v], -1) if torch.is_tensor(p) else np.stack([u, v], -1)
        return pix, z

    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) float64 unit world-space directions of the rays through every pixel centre."""
        j, i = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        pix = np.stack([j, i, np.ones_like(i)], -1)
        d_cam = pix @ np.linalg.inv(self.K).T
        d = d_cam @ self.rotation  # = R^T d_cam per pixel
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def with_image_size(self, height: int, width: int | None = None) -> "Camera":
        """The same view at another image size (intrinsics scaled; framing unchanged)."""
        width = height if width is None else width
        s = np.diag([width / self.width, height / self.height, 1.0])
        return Camera(s @ self.K, self.world_to_cam.copy(), height, width, self.name)

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {
            "name": self.name,
            "height": self.height,
            "width": self.width,
            "K": self.K.tolist(),
            "world_to_cam": self.world_to_cam.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        try:
            return cls(np.array(d["K"]), np.array(d["world_to_cam"]), d["height"], d["width"], d["name"])
        except (KeyError, TypeError, ValueError) as e:
            raise SkinfreeError(f"not a camera description ({type(e).__name__}: {e})") from None


def front_back_cameras(
    vertices: np.ndarray | torch.Tensor,
    image_size: int = IMAGE_SIZE,
    fov_deg: float = FOV_DEG,
    margin: float = MARGIN,
) -> list[Camera]:
    """The front and back cameras framing a mesh (the garment template, in the normalised body frame).

    Each camera looks along ±y at the centre of the mesh's bounding box (front on -y looking +y, back on
    +y looking -y, image up = +z) and is placed as close as the field of view allows with every vertex
    inside the image, ``margin`` (a fraction of the half-width) left free around the nearest-fitting
    vertex. The same cameras are used for the body so body images cover only the garment's region.

    Args:
        vertices: (N, 3) metres.
        image_size: square image side in pixels.
        fov_deg: full field of view (both axes).
        margin: free border as a fraction of the image half-size, in [0, 0.5).

    Returns:
        ``[front, back]``.
    """
    v = vertices.detach().cpu().numpy() if torch.is_tensor(vertices) else np.asarray(vertices)
    v = v.astype(np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise SkinfreeError(f"cannot frame cameras: vertices must be a non-empty (N, 3) array, got {v.shape}")
    if not np.isfinite(v).all():
        raise SkinfreeError("cannot frame cameras: vertices hold non-finite values")
    if int(image_size) < 1:
        raise SkinfreeError(f"image_size must be a positive number of pixels, got {image_size}")
    if not 0.0 < fov_deg < 170.0:
        raise SkinfreeError(f"fov_deg must be in (0, 170), got {fov_deg}")
    if not 0.0 <= margin < 0.5:
        raise SkinfreeError(f"margin must be in [0, 0.5), got {margin}")
    lo, hi = v.min(0), v.max(0)
    if not (hi - lo)[[0, 2]].max() > 0:
        raise SkinfreeError("cannot frame cameras: the mesh has no extent in x or z")
    c = (lo + hi) / 2
    t = math.tan(math.radians(fov_deg) / 2) * (1.0 - margin)
    lateral = np.maximum(np.abs(v[:, 0] - c[0]), np.abs(v[:, 2] - c[2]))
    res = int(image_size)
    f = (res / 2) / math.tan(math.radians(fov_deg) / 2)
    k = np.array([[f, 0.0, res / 2], [0.0, f, res / 2], [0.0, 0.0, 1.0]])
    cams = []
    for name, axes, sign in (("front", _FRONT_AXES, -1.0), ("back", _BACK_AXES, 1.0)):
        # depth of a vertex = dist + (offset along the viewing direction); need lateral <= t * depth.
        along = -sign * (v[:, 1] - c[1])
        dist = float(np.max(lateral / t - along))
        dist = max(dist, float(np.max(-along)) + 1e-3)  # keep every vertex in front of the camera
        centre = c.copy()
        centre[1] += sign * dist
        m = np.eye(4)
        m[:3, :3] = axes
        m[:3, 3] = -axes @ centre
        cams.append(Camera(k.copy(), m, res, res, name))
    return cams


def cameras_to_dicts(cameras: list[Camera]) -> list[dict]:
    return [c.to_dict() for c in cameras]


def cameras_from_dicts(ds: list[dict]) -> list[Camera]:
    return [Camera.from_dict(d) for d in ds]
