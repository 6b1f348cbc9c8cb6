"""Realism figures of a simulated dataset: how loose, how far from skinning and how wrinkled its garments are.

Per garment template (all figures in millimetres, degrees or per cent; inputs are metres):

- ``vertices``: template vertex count.
- ``ease_median_mm``, ``ease_p90_mm``: rest ease, the signed distance (positive outside) from each template
  vertex to the rest body surface at the template's body shape; ``ease_by_region`` splits it by the body
  region (:data:`REGIONS`) of each vertex's nearest body vertex.
- ``skinning_residual_mean_mm``, ``skinning_residual_p95_mm``: how much of the ground truth is *not* linear
  blend skinning: the template skinned with the weights of its nearest rest-body vertex, distance to the
  simulated vertices over every vertex of the sampled frames.
- ``wrinkle_angle_deg``: mean angle between the ground truth's vertex normals and those of its smoothed self
  (see :func:`wrinkle_angles`).
- ``inside_pct``, ``inside_max_pct``: simulated vertices inside the body, mean and max over all frames.
- ``sim_seconds_per_frame``: simulation wall time per simulated frame (settle frames included).
- ``clips``, ``frames``: clips used, and frames sampled from them for the residual and the wrinkle angle.

:func:`update_realism` stores them in ``manifest.json`` under ``realism``; ``skinfree data info`` prints them.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from skinfree.body.skinning import lbs, nearest_body_vertices, nearest_skinning_weights, skinning_transforms
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.garments.fitting import CanonicalBody
from skinfree.geometry.mesh import neighbour_mean, vertex_normals
from skinfree.geometry.sdf import BodySDF
from skinfree.io import atomic_write_json, read_json

REGIONS = ("torso", "arms", "legs", "head", "other")

# Bone-name prefixes of each region (anny / MakeHuman names; "other" catches bones of future bodies).
_REGION_PREFIXES = {
    "torso": ("root", "pelvis", "spine", "clavicle", "shoulder", "breast"),
    "arms": ("upperarm", "lowerarm", "wrist", "hand", "finger", "metacarpal", "thumb"),
    "legs": ("upperleg", "lowerleg", "foot", "toe"),
    "head": ("neck", "head", "jaw", "eye", "tongue", "teeth", "ear"),
}

DEFAULT_MAX_FRAMES = 24
SMOOTH_ITERATIONS = 10
SMOOTH_LAMBDA = 0.5


def bone_region(name: str) -> str:
    """The body region (one of :data:`REGIONS`) of a bone, from its name's prefix."""
    low = name.lower()
    for region, prefixes in _REGION_PREFIXES.items():
        if low.startswith(prefixes):
            return region
    return "other"


def vertex_regions(skinning_weights: np.ndarray | torch.Tensor, bone_names: list[str]) -> np.ndarray:
    """(V,) int64 index into :data:`REGIONS` of each body vertex: the region holding most of its weight.

    Args:
        skinning_weights: (V, J) skinning weights.
        bone_names: the J bone names.
    """
    w = np.asarray(skinning_weights, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != len(bone_names):
        raise SkinfreeError(f"skinning weights must be (V, {len(bone_names)}), got {w.shape}")
    onehot = np.zeros((len(bone_names), len(REGIONS)))
    onehot[np.arange(len(bone_names)), [REGIONS.index(bone_region(b)) for b in bone_names]] = 1.0
    return np.argmax(w @ onehot, axis=1)


def nearest_vertices(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N,) int64 index of the nearest of ``vertices`` (V, 3) to each of ``points`` (N, 3)."""
    return nearest_body_vertices(points, vertices)


def rest_ease(template_vertices: np.ndarray, body_vertices: np.ndarray, body_faces: np.ndarray) -> np.ndarray:
    """(N,) signed distance in metres (positive outside, winding-number sign) from each garment vertex
    (N, 3) to the body mesh ``body_vertices`` (V, 3), ``body_faces`` (F, 3)."""
    tv = np.asarray(template_vertices, np.float32)
    if tv.ndim != 2 or tv.shape[1] != 3:
        raise SkinfreeError(f"template vertices must be (N, 3), got {tv.shape}")
    sdf = BodySDF(np.asarray(body_vertices, np.float32)[None], np.asarray(body_faces), sign_mode="winding",
                  max_dist=2.0)
    d, _, _ = sdf.query(tv[None])
    return d[0].numpy().astype(np.float64)


def skin_template(
    template_vertices: np.ndarray,
    body_rest_vertices: np.ndarray,
    skinning_weights: np.ndarray | torch.Tensor,
    rest_transforms: np.ndarray | torch.Tensor,
    posed_transforms: np.ndarray | torch.Tensor,
) -> np.ndarray:
    """Linear blend skinning of a garment with the weights of its nearest rest-body vertex.

    The recipe of the ``lbs`` baseline (:mod:`skinfree.body.skinning`): skinning matrices are
    ``posed @ inverse(rest)`` per bone, blended by the weights. With anny, "rest" is the zero pose, which
    differs from anny's internal rest by a few mm at neck and fingers; skinning the zero-pose body this way
    rebuilds anny's posed body to ~0.01 mm mean (< 1 mm max) on generated motions.

    Args:
        template_vertices: (N, 3) rest-pose garment, metres.
        body_rest_vertices: (V, 3) rest-pose body at the same shape, metres.
        skinning_weights: (V, J) body skinning weights.
        rest_transforms: (J, 4, 4) rigid world bone transforms at the rest pose.
        posed_transforms: (T, J, 4, 4) world bone transforms of the posed frames.

    Returns:
        (T, N, 3) float32 skinned garment vertices, metres.
    """
    tv = np.asarray(template_vertices, np.float32)
    if tv.ndim != 2 or tv.shape[1] != 3:
        raise SkinfreeError(f"template vertices must be (N, 3), got {tv.shape}")
    w = nearest_skinning_weights(tv, body_rest_vertices, skinning_weights)  # (N, J)
    t = skinning_transforms(torch.as_tensor(np.asarray(posed_transforms)), torch.as_tensor(np.asarray(rest_transforms)))
    with torch.no_grad():
        return lbs(torch.from_numpy(tv), torch.from_numpy(w), t).numpy()


def skinning_residual(skinned: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(T, N) distance in metres from the skinned template ``skinned`` (T, N, 3) metres (:func:`skin_template`)
    to ``gt`` (T, N, 3) metres, per frame and vertex."""
    skinned, gt = np.asarray(skinned), np.asarray(gt, np.float64)
    if gt.shape != skinned.shape:
        raise SkinfreeError(f"ground truth must be {skinned.shape} like the skinned template, got {gt.shape}")
    return np.linalg.norm(skinned - gt, axis=-1)


def wrinkle_angles(
    vertices: np.ndarray, faces: np.ndarray, iterations: int = SMOOTH_ITERATIONS, lam: float = SMOOTH_LAMBDA
) -> np.ndarray:
    """(T, N) angle in degrees between the vertex normals of ``vertices`` (T, N, 3) metres and those of its
    Laplacian-smoothed self; NaN at vertices without a face.

    Smoothing: ``iterations`` (10) steps of uniform umbrella smoothing ``v <- v + lam * (mean(neighbours) - v)``
    with ``lam`` = 0.5, boundary vertices included (they move too), so it flattens folds and wrinkles of a few
    edge lengths and keeps the garment's large-scale shape.
    """
    v = np.asarray(vertices, np.float64)
    if v.ndim != 3 or v.shape[2] != 3:
        raise SkinfreeError(f"vertices must be (T, N, 3), got {v.shape}")
    t, n, _ = v.shape
    op = neighbour_mean(faces, n)
    flat = v.transpose(1, 0, 2).reshape(n, t * 3)  # every frame smoothed in one sparse product
    s = flat
    for _ in range(iterations):
        s = s + lam * (op @ s - s)
    smooth = s.reshape(n, t, 3).transpose(1, 0, 2)
    a, b = vertex_normals(v, faces), vertex_normals(smooth, faces)
    cos = np.clip((a * b).sum(-1), -1.0, 1.0)
    ang = np.degrees(np.arccos(cos))
    ang[(np.linalg.norm(a, axis=-1) == 0) | (np.linalg.norm(b, axis=-1) == 0)] = np.nan
    return ang


def wrinkle_angle(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Mean over vertices and frames of :func:`wrinkle_angles` (degrees) of ``vertices`` (T, N, 3)."""
    return float(np.nanmean(wrinkle_angles(vertices, faces)))


def _frame_indices(num_frames: int, max_frames: int | None) -> np.ndarray:
    if max_frames is None or num_frames <= max_frames:
        return np.arange(num_frames)
    return np.unique(np.linspace(0, num_frames - 1, max_frames).round().astype(np.int64))


def _sim_seconds(ds: GarmentDataset, cid: str) -> float | None:
    # read only this member of the npz (the vertices stay compressed on disk)
    with np.load(ds.clip_path(cid), allow_pickle=False) as z:
        return float(z["sim_seconds"]) if "sim_seconds" in z.files else None


def compute_realism(
    dataset: GarmentDataset, template: str, *, max_frames_per_clip: int | None = DEFAULT_MAX_FRAMES,
    progress: bool = False,
) -> dict:
    """The realism figures (see the module docstring) of one garment over its finished clips.

    Args:
        dataset: the dataset.
        template: a template name of the dataset.
        max_frames_per_clip: evenly spaced frames per clip for the skinning residual and the wrinkle angle
            (None: all); inside % and sim time always use every frame.
        progress: show a progress bar over clips.

    Returns:
        A JSON-ready dict of plain floats and ints.
    """
    from tqdm import tqdm

    if max_frames_per_clip is not None and max_frames_per_clip < 1:
        raise SkinfreeError(f"max_frames_per_clip must be at least 1, got {max_frames_per_clip}")
    tpl = dataset.template(template)
    cids = dataset.clip_ids(template=template)
    if not cids:
        raise SkinfreeError(f"garment {template!r} of {dataset.root} has no finished clip")
    body = dataset.body()
    faces = body.faces.numpy()
    weights = body.skinning_weights.numpy()
    shape0 = tpl.body_shape if tpl.body_shape is not None else body.default_shape()

    rest_v = body.rest_vertices(shape0).numpy()
    ease = rest_ease(tpl.vertices, rest_v, faces)
    region = vertex_regions(weights, body.bone_names)[nearest_vertices(tpl.vertices, rest_v)]
    by_region = {
        REGIONS[r]: {"median_mm": 1000 * float(np.median(ease[region == r])),
                     "p90_mm": 1000 * float(np.percentile(ease[region == r], 90))}
        for r in np.unique(region)
    }

    settle = int(dataset.manifest.get("sim", {}).get("settle_frames", 0))
    # the zero-pose body per shape, and the template refitted to it as generate() does for other shapes
    canon = CanonicalBody(body, tpl)
    residuals, angles, inside = [], [], []
    sim_s, sim_frames, sampled = 0.0, 0, 0
    for cid in tqdm(cids, desc=f"realism {template}", unit="clip", disable=not progress):
        c = dataset.load_clip(cid)
        rest = canon.rest(c.body_shape)
        idx = _frame_indices(c.num_frames, max_frames_per_clip)
        posed = body.forward(torch.from_numpy(c.motion.poses[idx]), torch.from_numpy(c.motion.root_translation[idx]),
                             c.body_shape).bone_transforms
        gt = c.garment_vertices[idx]
        sampled += len(idx)
        skinned = skin_template(canon.template_vertices(c.body_shape), rest.vertices[0].numpy(), weights,
                                rest.bone_transforms[0], posed)
        residuals.append(skinning_residual(skinned, gt).ravel())
        angles.append(wrinkle_angles(gt, tpl.faces).ravel())
        if "inside_fraction" in c.quality:
            inside.append(np.asarray(c.quality["inside_fraction"], np.float64))
        secs = _sim_seconds(dataset, cid)
        if secs is not None:
            sim_s += secs
            sim_frames += c.num_frames + settle
    res = np.concatenate(residuals)
    ins = np.concatenate(inside) if inside else None
    return {
        "vertices": int(tpl.num_vertices),
        "ease_median_mm": 1000 * float(np.median(ease)),
        "ease_p90_mm": 1000 * float(np.percentile(ease, 90)),
        "ease_by_region": by_region,
        "skinning_residual_mean_mm": 1000 * float(res.mean()),
        "skinning_residual_p95_mm": 1000 * float(np.percentile(res, 95)),
        "wrinkle_angle_deg": float(np.nanmean(np.concatenate(angles))),
        # None where the clips do not record it (hand-made datasets; generate() always does)
        "inside_pct": None if ins is None else 100 * float(ins.mean()),
        "inside_max_pct": None if ins is None else 100 * float(ins.max()),
        "sim_seconds_per_frame": float(sim_s / sim_frames) if sim_frames else None,
        "clips": len(cids),
        "frames": sampled,
    }


def stale_templates(dataset: GarmentDataset) -> list[str]:
    """Templates with finished clips whose stored realism figures are missing or count other clips."""
    stored = dataset.manifest.get("realism", {})
    out = []
    for name in dataset.template_names:
        n = len(dataset.clip_ids(template=name))
        if n and stored.get(name, {}).get("clips") != n:
            out.append(name)
    return out


def update_realism(
    root: str | os.PathLike, *, stale_only: bool = False, write: bool = True,
    max_frames_per_clip: int | None = DEFAULT_MAX_FRAMES, progress: bool = False,
) -> dict:
    """Compute the realism figures of every template with finished clips and store them in manifest.json.

    Templates without a finished clip are skipped (their stored figures, if any, are kept). The manifest is
    re-read just before the atomic write and only its ``realism`` key changes.

    Args:
        root: the dataset folder.
        stale_only: recompute only templates from :func:`stale_templates` (missing, or clips were added).
        write: store the result in manifest.json (False: only return it).
        max_frames_per_clip, progress: as in :func:`compute_realism`.

    Returns:
        template name -> figures, for every template that has figures (computed now or stored before).
    """
    ds = GarmentDataset(root)
    names = stale_templates(ds) if stale_only else [n for n in ds.template_names if ds.clip_ids(template=n)]
    realism = dict(ds.manifest.get("realism", {}))
    for name in names:
        realism[name] = compute_realism(ds, name, max_frames_per_clip=max_frames_per_clip, progress=progress)
    if write and names:
        mpath = ds.root / "manifest.json"
        manifest = read_json(mpath)  # fresh copy: keep whatever else changed meanwhile
        manifest["realism"] = {**manifest.get("realism", {}), **{n: realism[n] for n in names}}
        atomic_write_json(mpath, manifest)
    return realism
