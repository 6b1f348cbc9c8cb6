"""Ground-truth-like inputs for fusion checks: skinned + wrinkled garments and the images they render to.

Used by the oracle tests and the benchmark (fusion fed with images rendered from a known garment instead
of network output), and handy for anyone who wants to inspect fusion without a trained network.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from skinfree.body.base import BodyModel
from skinfree.garments.template import GarmentTemplate
from skinfree.geometry.frames import to_body_frame
from skinfree.geometry.mesh import vertex_normals
from skinfree.render.renderer import AttributeRenderer


def skin_garment(
    template: GarmentTemplate,
    body: BodyModel,
    poses: torch.Tensor,
    root_translation: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose a garment template by linear blend skinning with its nearest body vertex's weights.

    Args:
        template: rest-pose garment (fitted to the default body shape).
        body: the body model.
        poses: (T, J, 3) axis-angle body poses.
        root_translation: (T, 3) metres or None.

    Returns:
        garment (T, N, 3) and posed body (T, Vb, 3) vertices, both in the normalised body frame (metres).
    """
    shape = template.body_shape
    rest = body.forward(torch.zeros(1, len(body.bone_names), 3), None, shape)
    posed = body.forward(poses, root_translation, shape)
    nn = cKDTree(rest.vertices[0].numpy()).query(template.vertices)[1]
    w = body.skinning_weights[nn]  # (N, J)
    rel = posed.bone_transforms @ torch.linalg.inv(rest.bone_transforms)  # (T, J, 4, 4)
    x = torch.from_numpy(template.vertices)
    xh = torch.cat([x, torch.ones(len(x), 1)], 1)  # (N, 4)
    m = torch.einsum("nj,tjab->tnab", w, rel)
    g = torch.einsum("tnab,nb->tna", m, xh)[..., :3]
    return to_body_frame(g, posed.root_transform), to_body_frame(posed.vertices, posed.root_transform)


def add_wrinkles(
    vertices: torch.Tensor,
    faces: torch.Tensor | np.ndarray,
    amplitude: float = 0.004,
    wavelength: float = 0.06,
    seed: int = 0,
    waves: int = 3,
) -> torch.Tensor:
    """Add smooth folds along the vertex normals: a sum of ``waves`` plane waves in 3D.

    ``x' = x + n(x) * (amplitude / sqrt(waves)) * sum_k sin(2 pi (d_k . x) / wavelength + phi_k)``, with random unit
    directions ``d_k`` and phases ``phi_k`` from ``seed``.

    Args:
        vertices: (B, N, 3) or (N, 3) metres.
        faces: (F, 3).
    """
    v = vertices if vertices.ndim == 3 else vertices[None]
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(waves, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    phi = rng.uniform(0, 2 * np.pi, size=waves)
    d_t = torch.as_tensor(d, dtype=v.dtype)
    phi_t = torch.as_tensor(phi, dtype=v.dtype)
    n = vertex_normals(v, torch.as_tensor(np.asarray(faces)))
    h = torch.sin(2 * np.pi * (v @ d_t.T) / wavelength + phi_t).sum(-1) * (amplitude / np.sqrt(waves))
    out = v + n * h[..., None]
    return out if vertices.ndim == 3 else out[0]


def oracle_images(
    renderer: AttributeRenderer, vertices: torch.Tensor, faces: torch.Tensor | np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    """Position and normal images of a known deformed garment, as a perfect transfer network would give.

    Args:
        renderer: the template's renderer.
        vertices: (B, N, 3) deformed vertices, metres, normalised body frame.
        faces: (F, 3) the template's triangles.

    Returns:
        positions (B, V, 3, H, W) metres and unit normals (B, V, 3, H, W) (interpolated vertex normals,
        re-normalised per pixel; zero outside the silhouette).
    """
    pos = renderer(vertices)
    nrm = renderer(vertex_normals(vertices, torch.as_tensor(np.asarray(faces))))
    nrm = nrm / nrm.norm(dim=2, keepdim=True).clamp_min(1e-12)
    return pos, nrm * renderer.mask[None]
