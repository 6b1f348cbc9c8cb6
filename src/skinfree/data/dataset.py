"""Reading a generated dataset: manifest, garment templates and per-clip simulation results.

Layout of a dataset folder::

    manifest.json            what was asked for: templates, body shapes, clips, split, settings, versions
    templates/<name>.npz     GarmentTemplate files
    clips/<clip_id>.npz      one finished clip (written atomically; its presence means "done")
    clips/<clip_id>.failed.json   why a clip failed (simulation exploded...); never a data file
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from skinfree.body import BodyModel, get_body
from skinfree.errors import SkinfreeError
from skinfree.garments.template import GarmentTemplate, template_path
from skinfree.io import load_npz, read_json
from skinfree.motion.clip import MotionClip

DATASET_FORMAT = "skinfree-dataset"
DATASET_VERSION = 1


@dataclass
class ClipRecord:
    """One simulated clip.

    Attributes:
        clip_id: unique id, ``"<template>__<shape_id>__<motion>"``.
        template: name of the garment template.
        shape_id: name of the body shape (key of ``manifest["body_shapes"]``).
        body_shape: (S,) float32 body shape parameters.
        motion: the body motion (poses, root translation, fps).
        garment_vertices: (T, N, 3) float32 simulated garment vertices, metres, world frame.
        quality: per-frame figures, each (T,): ``inside_fraction``, ``max_depth_m``, ``max_stretch``.
        split: ``"train"``, ``"val"`` or ``"test"``.
    """

    clip_id: str
    template: str
    shape_id: str
    body_shape: np.ndarray
    motion: MotionClip
    garment_vertices: np.ndarray
    quality: dict[str, np.ndarray]
    split: str

    @property
    def num_frames(self) -> int:
        return int(self.garment_vertices.shape[0])


def clip_id(template: str, shape_id: str, motion: str) -> str:
    return f"{template}__{shape_id}__{motion}"


def check_output_folder(out: Path) -> None:
    """Raise :class:`SkinfreeError` unless a dataset may be written to ``out``: absent, an empty folder, or a
    folder holding a dataset's manifest already (whose plan the writer then checks)."""
    if out.exists() and not out.is_dir():
        raise SkinfreeError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / "manifest.json").exists():
        raise SkinfreeError(f"{out} is not empty and holds no skinfree dataset; choose another --out")


def make_output_folder(out: Path) -> None:
    """Create the dataset folder ``out`` (and its parents); a one-line error where that fails."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SkinfreeError(f"cannot create {out}: {e.strerror}") from None


def read_manifest(out: Path, plan_digest: str) -> dict:
    """The manifest of the dataset folder ``out``, checked to describe the plan whose digest is ``plan_digest``.

    Raises:
        SkinfreeError: the manifest is not a skinfree dataset's, or another plan's.
    """
    old = read_json(out / "manifest.json")
    if old.get("format") != DATASET_FORMAT:
        raise SkinfreeError(f"{out} holds something that is not a skinfree dataset; choose another --out")
    if old.get("plan_digest") != plan_digest:
        raise SkinfreeError(f"{out} holds a different dataset (preset {old.get('preset', {}).get('name')!r}, "
                            f"garments {sorted(old.get('templates', {}))}); choose another --out")
    return old


class GarmentDataset:
    """A dataset folder written by ``skinfree data generate`` (see the module docstring)."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        mpath = self.root / "manifest.json"
        if not mpath.exists():
            raise SkinfreeError(f"{self.root} is not a skinfree dataset (no manifest.json)")
        self.manifest = read_json(mpath)
        if self.manifest.get("format") != DATASET_FORMAT:
            raise SkinfreeError(f"{mpath} is not a skinfree dataset manifest")

    # -- what the manifest asks for -------------------------------------------------------------
    @property
    def planned_clips(self) -> dict[str, dict]:
        """clip_id -> {template, shape_id, motion, split, seed, ...} for every planned clip."""
        return self.manifest["clips"]

    @property
    def template_names(self) -> list[str]:
        return sorted(self.manifest["templates"])

    def clip_path(self, cid: str) -> Path:
        return self.root / "clips" / f"{cid}.npz"

    def failed_path(self, cid: str) -> Path:
        return self.root / "clips" / f"{cid}.failed.json"

    # -- what exists -----------------------------------------------------------------------------
    def clip_ids(self, split: str | None = None, template: str | None = None) -> list[str]:
        """Finished clips (sorted), optionally only one split and/or one template."""
        out = []
        for cid, info in sorted(self.planned_clips.items()):
            if split is not None and info["split"] != split:
                continue
            if template is not None and info["template"] != template:
                continue
            if self.clip_path(cid).exists():
                out.append(cid)
        return out

    def failed_clips(self) -> dict[str, dict]:
        return {
            cid: read_json(self.failed_path(cid))
            for cid in sorted(self.planned_clips)
            if self.failed_path(cid).exists()
        }

    def template(self, name: str) -> GarmentTemplate:
        """The garment template called ``name`` (loaded once)."""
        if name not in self.manifest["templates"]:
            raise SkinfreeError(f"dataset {self.root} has no garment template {name!r} (has: {self.template_names})")
        return self._templates[name]

    @cached_property
    def _templates(self) -> dict[str, GarmentTemplate]:
        return {n: GarmentTemplate.load(template_path(self.root, n)) for n in self.manifest["templates"]}

    def sim_settings(self, template: str) -> dict:
        """The :class:`~skinfree.sim.cloth.SimConfig` fields the clips of ``template`` were simulated with: the
        dataset's settings and that garment's own overrides (``manifest["sim_templates"]``)."""
        own = self.manifest.get("sim_templates", {}).get(template, {})
        return {**self.manifest["sim"], **own}

    def body(self) -> BodyModel:
        """The body model the clips were simulated with (``manifest["body"]``; anny where it is not named)."""
        return get_body(self.manifest.get("body", "anny"))

    def body_shape(self, shape_id: str) -> np.ndarray:
        return np.asarray(self.manifest["body_shapes"][shape_id], dtype=np.float32)

    def load_clip(self, cid: str) -> ClipRecord:
        """Read one finished clip; a one-line error if it was not generated or is corrupt."""
        if cid not in self.planned_clips:
            raise SkinfreeError(f"dataset {self.root} has no clip {cid!r}")
        path = self.clip_path(cid)
        if not path.exists():
            raise SkinfreeError(f"clip {cid!r} has not been generated yet (run `skinfree data generate` again)")
        z = load_npz(path)
        info = self.planned_clips[cid]
        motion = MotionClip(
            name=info["motion"],
            poses=z["poses"],
            root_translation=z["root_translation"],
            fps=float(z["fps"]),
            bone_names=[str(b) for b in z["bone_names"]],
        )
        quality = {k[len("q_"):]: z[k] for k in z if k.startswith("q_")}
        return ClipRecord(
            clip_id=cid,
            template=info["template"],
            shape_id=info["shape_id"],
            body_shape=z["body_shape"].astype(np.float32),
            motion=motion,
            garment_vertices=z["garment_vertices"].astype(np.float32),
            quality=quality,
            split=info["split"],
        )

    def body_vertices(self, clip: ClipRecord) -> torch.Tensor:
        """(T, V, 3) float32 posed body vertices of ``clip``, rebuilt from its poses and shape."""
        return self.pose_body(clip).vertices

    def pose_body(self, clip: ClipRecord):
        """The :class:`~skinfree.body.BodyOutput` of ``clip`` (vertices, bone and root transforms)."""
        body = self.body()
        clip.motion.check_bones(body.bone_names)
        return body.forward(
            torch.from_numpy(clip.motion.poses), torch.from_numpy(clip.motion.root_translation), clip.body_shape
        )
