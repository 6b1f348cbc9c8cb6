"""Turning a simulated-garment data set of SMPL sequences into a skinfree dataset folder.

A reader (:mod:`.vto`, :mod:`.cloth3d`) lists the sequences of a source folder and loads one at a time as
SMPL parameters plus garment vertices in the data set's own frame. :func:`import_dataset` then writes exactly
what ``skinfree data generate`` writes (see :mod:`skinfree.data.dataset`), so ``train``, ``evaluate`` and
``benchmark`` read it unchanged:

* ``manifest.json``: ``body`` is the SMPL body's name (``smpl:/abs/path/SMPL_NEUTRAL.pkl``), one body shape per
  subject, one clip per (garment, sequence), a train/test split by motion, an ``import`` record;
* ``templates/<garment>.npz``: the garment at the body's zero pose -- the reader's rest mesh where the data set
  has one (CLOTH3D), else a chosen frame of its first sequence carried to the zero pose by inverse skinning
  (nearest-body-vertex weights), on that sequence's body shape; no pins (nothing is simulated);
* ``clips/<clip>.npz``: garment vertices, poses, root translation, fps, bone names, body shape and the same
  per-frame quality figures a simulation records (penetration into the body, edge stretch against the
  template), all in skinfree's world (z-up, metres, facing -y).

Every file is written atomically. The whole source is read and checked before anything is written, so bad
input leaves no dataset behind; an interrupted import keeps its finished clips and the same command
continues it.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from skinfree.body import get_body
from skinfree.body.skinning import inverse_lbs, nearest_body_vertices, skinning_transforms
from skinfree.body.smpl_body import SmplBody
from skinfree.data.dataset import (DATASET_FORMAT, DATASET_VERSION, GarmentDataset, check_output_folder, clip_id,
                                   make_output_folder, read_manifest)
from skinfree.data.realism import update_realism
from skinfree.errors import SkinfreeError
from skinfree.garments.template import GarmentTemplate, template_path
from skinfree.geometry.sdf import BodySDF
from skinfree.io import atomic_save_npz, atomic_write_json, remove_stale_temps
from skinfree.sim.quality import frame_quality

# A garment whose vertices lie farther than this (median, metres) from the body was not simulated on it.
MAX_MEDIAN_DISTANCE = 0.10


@dataclass
class SourceSequence:
    """One simulated sequence of a source data set (what a reader's scan finds).

    Attributes:
        source: the file or folder it is read from (absolute).
        garment: garment (template) name.
        motion: sequence id, e.g. ``"01_01"``.
        subject: subject (body) id.
        shape: (S,) float32 SMPL betas.
        num_frames: frames in the source.
        fps: frame rate the source gives, or None.
        key: reader-specific locator inside ``source`` (e.g. CLOTH3D's garment file stem).
    """

    source: str
    garment: str
    motion: str
    subject: str
    shape: np.ndarray
    num_frames: int
    fps: float | None = None
    key: str = ""


@dataclass
class SequenceData:
    """One sequence as SMPL parameters and garment vertices, in the data set's frame (metres).

    Attributes:
        poses: (T, J, 3) float32 SMPL axis-angle radians.
        transl: (T, 3) float32 SMPL translation: the body is ``smpl(poses, shape) + transl``.
        garment: (T, N, 3) float32 garment vertices.
        faces: (F, 3) int64 garment triangles.
        rest_garment: (N, 3) float32 the garment at the body's zero pose, if the data set has one: relative to
            the pelvis joint or not, in SMPL's axes or z-up (whichever fits the zero-pose body is taken).
    """

    poses: np.ndarray
    transl: np.ndarray
    garment: np.ndarray
    faces: np.ndarray
    rest_garment: np.ndarray | None = None


class Reader(Protocol):
    """What a data set reader provides."""

    format: str

    def files(self, root: Path) -> list[Path]:
        """The files that define the source (their names and sizes identify it for resuming)."""

    def scan(self, root: Path, body) -> list[SourceSequence]:
        """Every sequence under ``root``, each read and checked (one-line SkinfreeError on bad input)."""

    def load(self, seq: SourceSequence, body) -> SequenceData:
        """The data of one sequence."""


@dataclass
class ImportOptions:
    """Choices that define an imported dataset (its digest tells datasets apart).

    Attributes:
        test: motions (sequence ids) held out for the test split; None: every 5th motion in sorted order
            (the last one when there are fewer than 5).
        fps: frame rate to record; None: the source's, else 30.
        stride: keep every ``stride``-th frame (the recorded fps is divided by it).
        max_frames: keep at most this many frames per clip (after the stride); None: all.
        template_frame: the frame (of the garment's first sequence) unposed into the template when the
            source has no rest mesh.
        up: ``"auto"``, ``"y"`` or ``"z"``: the data's up axis (auto: from the first sequence's skeleton).
    """

    test: list[str] | None = None
    fps: float | None = None
    stride: int = 1
    max_frames: int | None = None
    template_frame: int = 0
    up: str = "auto"
    extra: dict = field(default_factory=dict)

    def check(self) -> None:
        if self.stride < 1:
            raise SkinfreeError(f"--stride must be at least 1, got {self.stride}")
        if self.max_frames is not None and self.max_frames < 2:
            raise SkinfreeError(f"--max-frames must be at least 2, got {self.max_frames}")
        if self.fps is not None and not (np.isfinite(self.fps) and self.fps > 0):
            raise SkinfreeError(f"--fps must be positive, got {self.fps}")
        if self.template_frame < 0:
            raise SkinfreeError(f"--template-frame must be >= 0, got {self.template_frame}")
        if self.up not in ("auto", "y", "z"):
            raise SkinfreeError(f"--up must be auto, y or z, got {self.up!r}")

    def to_dict(self) -> dict:
        return {"test": sorted(self.test) if self.test else None, "fps": self.fps, "stride": self.stride,
                "max_frames": self.max_frames, "template_frame": self.template_frame, "up": self.up,
                **self.extra}


_SAFE = re.compile(r"[^A-Za-z0-9_.@-]+")


def safe_name(s: str) -> str:
    """A name usable in file names and clip ids (other characters become ``-``; no ``__``)."""
    out = _SAFE.sub("-", str(s)).strip("-.") or "x"
    return re.sub("_{2,}", "_", out)


def garment_kind(name: str) -> tuple[str, bool]:
    """(garment type of :data:`~skinfree.garments.template.GARMENT_TYPES`, loose) guessed from a name."""
    low = name.lower()
    for key, kind, loose in (("skirt", "skirt", True), ("dress", "dress", True), ("trouser", "pants", False),
                             ("pant", "pants", False), ("short", "pants", False), ("shirt", "tshirt", False),
                             ("top", "tshirt", False)):
        if key in low:
            return kind, loose
    return "custom", False


def _versions() -> dict[str, str]:
    import platform

    out = {"python": platform.python_version()}
    for pkg in ("skinfree", "smplx", "torch", "numpy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def _frames(n: int, opts: ImportOptions) -> np.ndarray:
    idx = np.arange(0, n, opts.stride)
    return idx[: opts.max_frames] if opts.max_frames else idx


def _split(motions: list[str], test: list[str] | None) -> set[str]:
    """The motions of the test split."""
    motions = sorted(set(motions))
    if test:
        unknown = sorted(set(test) - set(motions))
        if unknown:
            raise SkinfreeError(f"--test names motions the source does not have: {', '.join(unknown)} "
                                f"(has: {', '.join(motions[:12])}{' ...' if len(motions) > 12 else ''})")
        if set(test) >= set(motions):
            raise SkinfreeError("--test holds out every motion: nothing is left to train on")
        return set(test)
    if len(motions) < 2:
        return set()
    if len(motions) < 5:
        return {motions[-1]}
    return {m for k, m in enumerate(motions) if k % 5 == 4}


def to_world(body, data: SequenceData, shape: np.ndarray, up: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(poses (T, J, 3), root translation (T, 3), garment (T, N, 3)) in skinfree's world, float32."""
    poses, root = body.from_model_frame(data.poses, data.transl, shape, up)
    m = body.data_to_world(up)
    return poses, root, (np.asarray(data.garment, np.float32) @ m.T).astype(np.float32)


def build_template(name: str, body, data: SequenceData, shape: np.ndarray, up: str, frame: int,
                   where: str) -> GarmentTemplate:
    """The garment ``name`` at the body's zero pose for ``shape`` (see the module docstring).

    Raises:
        SkinfreeError: ``frame`` is past the sequence, or the garment is not on this body (too far from it).
    """
    from scipy.spatial import cKDTree

    kind, loose = garment_kind(name)
    t = len(data.poses)
    if not 0 <= frame < t:
        raise SkinfreeError(f"--template-frame {frame} is past the {t} frames of {where}")
    poses, root, garment = to_world(body, data, shape, up)
    posed = body.forward(torch.from_numpy(poses[frame : frame + 1]), torch.from_numpy(root[frame : frame + 1]), shape)
    bv = posed.vertices[0].numpy()
    dist = cKDTree(bv).query(garment[frame])[0]
    if np.median(dist) > MAX_MEDIAN_DISTANCE:
        raise SkinfreeError(
            f"{where}: the garment lies {100 * np.median(dist):.0f} cm (median) from the body on frame {frame}; "
            f"was it simulated on this body model ({body.name})? (or pass --up y / --up z)")
    rest_body = body.forward(torch.zeros(1, len(body.bone_names), 3), None, shape)
    v = None
    if data.rest_garment is not None:
        # a rest mesh sits on the zero-pose body, in SMPL's model frame or already z-up: take the one that fits
        tree = cKDTree(rest_body.vertices[0].numpy())
        pelvis = rest_body.bone_transforms[0, 0, :3, 3].numpy()
        r = np.asarray(data.rest_garment, np.float32)
        cands = [r @ body.data_to_world(a).T + off for a in ("y", "z") for off in (pelvis, 0.0)]
        errs = [float(np.median(tree.query(c)[0])) for c in cands]
        if min(errs) <= MAX_MEDIAN_DISTANCE:
            v = cands[int(np.argmin(errs))]
    if v is None:  # carry the chosen frame to the zero pose by inverse skinning
        tr = skinning_transforms(posed.bone_transforms, rest_body.bone_transforms[0])
        g = torch.from_numpy(garment[frame : frame + 1])
        idx = nearest_body_vertices(garment[frame], bv)
        for _ in range(3):
            # weights of the nearest body vertex; re-picked at the zero pose, where skinning weights are defined
            v = inverse_lbs(g, body.skinning_weights[torch.from_numpy(idx)], tr)[0].numpy()
            idx_new = nearest_body_vertices(v, rest_body.vertices[0].numpy())
            if np.array_equal(idx_new, idx):
                break
            idx = idx_new
    return GarmentTemplate(name, kind, v, data.faces, loose=loose, body_shape=np.asarray(shape, np.float32))


def clip_quality(body, poses: np.ndarray, root: np.ndarray, shape: np.ndarray, garment: np.ndarray,
                 template: GarmentTemplate) -> tuple[torch.Tensor, dict[str, np.ndarray]]:
    """Posed body vertices (T, V, 3) and the per-frame quality figures a simulation records (each (T,)):
    ``inside_fraction``, ``max_depth_m`` and ``max_stretch`` (edge length over the template's)."""
    bv = body.forward(torch.from_numpy(poses), torch.from_numpy(root), shape).vertices
    edges = template.edges()
    rest_len = np.linalg.norm(template.vertices[edges[:, 0]] - template.vertices[edges[:, 1]], axis=1)
    sdf = BodySDF(bv[:1], body.faces, sign_mode="winding")
    q = {k: np.zeros(len(garment)) for k in ("inside_fraction", "max_depth_m", "max_stretch")}
    for i in range(len(garment)):
        sdf.update(bv[i : i + 1])
        for k, val in frame_quality(garment[i], sdf, edges, rest_len).items():
            q[k][i] = val
    return bv, q


def _source_digest(reader: Reader, root: Path, body, opts: ImportOptions) -> tuple[str, list[Path]]:
    files = reader.files(root)
    listing = [(str(p.relative_to(root)), p.stat().st_size) for p in files]
    d = {"format": reader.format, "files": listing, "body": body.name, "body_size": body.file.stat().st_size,
         "options": opts.to_dict()}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16], files


def _plan(reader: Reader, seqs: list[SourceSequence], opts: ImportOptions) -> tuple[dict, dict, dict]:
    """(clips, body shapes, clip -> SourceSequence) of the dataset to write."""
    shapes: dict[str, np.ndarray] = {}
    shape_of: dict[int, str] = {}
    for k, s in enumerate(seqs):
        base = safe_name(s.subject)
        sid = base
        n = 1
        while sid in shapes and not np.allclose(shapes[sid], s.shape, atol=1e-6):
            n += 1
            sid = f"{base}-{n}"
        shapes[sid] = np.asarray(s.shape, np.float32)
        shape_of[k] = sid
    test = _split([safe_name(s.motion) for s in seqs], [safe_name(m) for m in opts.test] if opts.test else None)
    clips, where = {}, {}
    for k, s in enumerate(seqs):
        motion = safe_name(s.motion)
        cid = clip_id(safe_name(s.garment), shape_of[k], motion)
        if cid in clips:
            raise SkinfreeError(f"{s.source} and {where[cid].source} are the same clip {cid} "
                                "(same garment, subject and sequence)")
        n = len(_frames(s.num_frames, opts))
        fps = (opts.fps or s.fps or 30.0) / opts.stride
        clips[cid] = {"template": safe_name(s.garment), "shape_id": shape_of[k], "motion": motion,
                      "split": "test" if motion in test else "train", "kind": f"import:{reader.format}",
                      "source": s.source, "key": s.key, "seed": 0, "num_frames": n, "source_frames": s.num_frames,
                      "fps": fps}
        where[cid] = s
    return clips, {k: v.tolist() for k, v in shapes.items()}, where


def _template_info(tpl: GarmentTemplate, source: str) -> dict:
    return {"garment_type": tpl.garment_type, "num_vertices": tpl.num_vertices, "num_faces": int(len(tpl.faces)),
            "num_pins": 0, "loose": bool(tpl.loose), "source": source, "fabric": None, "draped": False}


def _make_templates(reader: Reader, body, clips: dict, where: dict, opts: ImportOptions, up: str,
                    names: list[str] | None = None) -> dict[str, GarmentTemplate]:
    """Build the templates (all, or ``names``) from the first clip of each garment."""
    out = {}
    for cid in sorted(clips):
        g = clips[cid]["template"]
        if g in out or (names is not None and g not in names):
            continue
        s = where[cid]
        data = reader.load(s, body)
        out[g] = build_template(g, body, data, s.shape, up, opts.template_frame, f"{s.source}")
    return out


def _stored_sequence(info: dict, shapes: dict) -> SourceSequence:
    return SourceSequence(info["source"], info["template"], info["motion"], info["shape_id"],
                          np.asarray(shapes[info["shape_id"]], np.float32), info["source_frames"], None, info["key"])


def import_dataset(reader: Reader, source: str | os.PathLike, out: str | os.PathLike, body_name: str,
                   opts: ImportOptions | None = None, progress: bool = True) -> dict:
    """Import (or finish importing) the data set at ``source`` into the dataset folder ``out``.

    Args:
        reader: the data set's reader.
        source: its folder.
        out: the dataset folder (created; run again to resume).
        body_name: the SMPL body the data set was simulated with (``smpl:PATH``...).
        opts: see :class:`ImportOptions`.
        progress: show a progress bar.

    Returns:
        {"done": [clip ids written now], "skipped": finished before, "seconds": s}.
    """
    from tqdm import tqdm

    opts = opts or ImportOptions()
    opts.check()
    root = Path(source)
    if not root.is_dir():
        raise SkinfreeError(f"{root} is not a folder")
    body = get_body(body_name)
    if not isinstance(body, SmplBody):
        raise SkinfreeError(f"{reader.format} data are SMPL sequences: pass --body smpl:/path/to/models "
                            f"(got {body_name!r})")
    out = Path(out)
    check_output_folder(out)
    digest, files = _source_digest(reader, root, body, opts)
    if not files:
        raise SkinfreeError(f"no {reader.format} sequences under {root}")
    fresh: dict[str, GarmentTemplate] = {}
    if (out / "manifest.json").exists():
        manifest = read_manifest(out, digest)
    else:
        manifest, fresh = _new_manifest(reader, root, body, opts, digest)
        make_output_folder(out)
        atomic_write_json(out / "manifest.json", manifest)
    clips = manifest["clips"]
    # templates: written now, or rebuilt if an earlier run stopped before writing them
    missing = [n for n in manifest["templates"] if not template_path(out, n).exists()]
    if missing and not fresh:
        where = {c: _stored_sequence(i, manifest["body_shapes"]) for c, i in clips.items()}
        fresh = _make_templates(reader, body, clips, where, opts, manifest["import"]["up"], missing)
    for n in missing:
        fresh[n].save(template_path(out, n))
    ds = GarmentDataset(out)
    todo = [c for c in sorted(clips) if not ds.clip_path(c).exists()]
    summary = {"done": [], "skipped": len(clips) - len(todo), "seconds": 0.0}
    t0 = time.perf_counter()
    bar = tqdm(todo, desc=f"importing {reader.format}", unit="clip", disable=not progress, dynamic_ncols=True)
    for cid in bar:
        _import_clip(reader, ds, cid, body, opts)
        summary["done"].append(cid)
    bar.close()
    summary["seconds"] = time.perf_counter() - t0
    if ds.clip_ids():
        update_realism(out, stale_only=True)
    return summary


def _new_manifest(reader: Reader, root: Path, body, opts: ImportOptions,
                  digest: str) -> tuple[dict, dict[str, GarmentTemplate]]:
    """The manifest of a new import of ``root`` (its plan digest ``digest``) and the templates it names, from
    a scan that reads and checks every sequence before anything is written."""
    seqs = reader.scan(root, body)
    if not seqs:
        raise SkinfreeError(f"no {reader.format} sequences under {root}")
    clips, shapes, where = _plan(reader, seqs, opts)
    first = where[sorted(clips)[0]]
    up = opts.up
    if up == "auto":
        up = body.detect_up_axis(reader.load(first, body).poses, first.shape)
    fresh = _make_templates(reader, body, clips, where, opts, up)
    manifest = {
        "format": DATASET_FORMAT,
        "version": DATASET_VERSION,
        "plan_digest": digest,
        "preset": {"name": f"import:{reader.format}", "source": str(root.resolve()), **opts.to_dict()},
        "body": body.name,
        "body_shapes": shapes,
        "templates": {n: _template_info(t, f"import:{reader.format}") for n, t in fresh.items()},
        "clips": clips,
        "split": {s: sorted(c for c, i in clips.items() if i["split"] == s) for s in ("train", "test")},
        "import": {"format": reader.format, "source": str(root.resolve()), "up": up,
                   "template_frame": opts.template_frame},
        "versions": _versions(),
        "seeds": {c: 0 for c in clips},
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    return manifest, fresh


def _import_clip(reader: Reader, ds: GarmentDataset, cid: str, body, opts: ImportOptions) -> None:
    """Read clip ``cid`` of the import ``ds`` from its source, carry it into skinfree's world and write it
    atomically with its quality figures."""
    info = ds.planned_clips[cid]
    remove_stale_temps(ds.clip_path(cid))
    s = _stored_sequence(info, ds.manifest["body_shapes"])
    data = reader.load(s, body)
    idx = _frames(len(data.poses), opts)
    data = SequenceData(data.poses[idx], data.transl[idx], data.garment[idx], data.faces)
    poses, root_tr, garment = to_world(body, data, s.shape, ds.manifest["import"]["up"])
    tpl = ds.template(info["template"])
    if garment.shape[1] != tpl.num_vertices or not np.array_equal(data.faces, tpl.faces):
        raise SkinfreeError(f"{s.source}: the garment has {garment.shape[1]} vertices / other faces than the "
                            f"{info['template']!r} template ({tpl.num_vertices} vertices) of its other sequences")
    _, quality = clip_quality(body, poses, root_tr, s.shape, garment, tpl)
    atomic_save_npz(
        ds.clip_path(cid),
        garment_vertices=garment,
        poses=poses.astype(np.float32),
        root_translation=root_tr.astype(np.float32),
        fps=np.array(info["fps"]),
        bone_names=np.array(body.bone_names),
        body_shape=np.asarray(s.shape, np.float32),
        **{f"q_{k}": v for k, v in quality.items()},
    )
