"""Position and normal images of a generated dataset, for training the transfer networks (paper §3.1-3.2).

Everything slow is computed once and kept in ``<dataset>/render_cache/`` (all writes atomic):

- ``<template>_<res>.npz``: the garment template raster (cameras included).
- ``<template>_<res>_body_<shape>.npz``: the raster of the *template body* (rest pose of a body shape,
  normalised) seen by the same garment cameras (paper: "the same cameras as for the garment").
- ``encoding.json``: the dataset's position bounds (from the train split), shared by garment and body.
- ``clips/<clip_id>.npy`` + ``.json``: per frame, normalised garment positions and normals and the
  normalised positions and normals of the body vertices the body raster can ever use, float32.

Images are made per item from the cached vertex attributes by one gather through the fixed rasters
(~1 ms), so an epoch never poses a body, recomputes a normal or re-rasterises a mesh. Per-vertex caching
rather than per-pixel: at 256 px a frame's images take 3 MB even in float16 (a 100-clip dataset: tens of GB),
while its vertex attributes take ~0.2 MB at any image size and keep full float32 precision.
"""

from __future__ import annotations

import hashlib
import logging
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.geometry.frames import to_body_frame
from skinfree.geometry.mesh import vertex_normals
from skinfree.io import atomic_path, atomic_write_json, read_json
from skinfree.render.cameras import FOV_DEG, IMAGE_SIZE, MARGIN, Camera, front_back_cameras
from skinfree.render.encoding import PositionEncoding, encode_normals
from skinfree.render.raster import TemplateRaster, mesh_fingerprint, rasterize_template
from skinfree.render.renderer import AttributeRenderer

log = logging.getLogger(__name__)

CACHE_DIR = "render_cache"
CLIP_CACHE_VERSION = 1
ENCODING_FORMAT = "skinfree-render-encoding"
IMAGE_KEYS = ("template_pos", "template_nrm", "body_pos", "body_nrm", "target_pos", "target_nrm")


def _shape_key(body_shape: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(body_shape, dtype=np.float32).tobytes()).hexdigest()[:10]


def body_vertex_subset(rest_body: np.ndarray | torch.Tensor, faces, cameras: list[Camera]) -> np.ndarray:
    """(S,) int64 sorted ids of the body vertices any raster of these cameras can use.

    The corners of every triangle in front of the cameras whose projected bounding box meets the image
    rectangle: a superset of the corners of every covered triangle, at any image size (the framing of a
    view does not depend on its pixel count).
    """
    v = torch.as_tensor(np.asarray(rest_body) if not torch.is_tensor(rest_body) else rest_body, dtype=torch.float64)
    f = torch.as_tensor(np.asarray(faces) if not torch.is_tensor(faces) else faces).long()
    used = torch.zeros(v.shape[0], dtype=torch.bool)
    for cam in cameras:
        uv, z = cam.project(v)
        p = uv[f]
        lo, hi = p.amin(1), p.amax(1)
        hit = (lo[:, 0] < cam.width) & (hi[:, 0] > 0) & (lo[:, 1] < cam.height) & (hi[:, 1] > 0)
        hit &= (z[f] > 0).all(1)
        used[f[hit].reshape(-1)] = True
    return torch.nonzero(used).squeeze(1).numpy()


def render_body_images(
    body_vertices: torch.Tensor | np.ndarray,
    root_transform: torch.Tensor | np.ndarray,
    body_renderer: AttributeRenderer,
    encoding: PositionEncoding,
    faces: torch.Tensor | np.ndarray | None = None,
) -> dict[str, torch.Tensor]:
    """Posed body images for a new motion (prediction time; no ground-truth garment needed).

    Args:
        body_vertices: (T, Vb, 3) posed body vertices in world coordinates, metres.
        root_transform: (T, 4, 4) the body's global rigid transforms (``BodyOutput.root_transform``).
        body_renderer: renderer over the template-body raster (see :meth:`RenderCache.body_renderer`).
        encoding: the dataset's position encoding.
        faces: (F, 3) body triangles for the normals (the raster's faces if omitted).

    Returns:
        ``body_pos``, ``body_nrm``: (T, V, 3, H, W) float32 encodings in [0, 1]; ``body_mask``: (V, 1, H, W).
    """
    bv = torch.as_tensor(body_vertices, dtype=torch.float32)
    if bv.ndim != 3 or bv.shape[1] != body_renderer.num_vertices:
        raise SkinfreeError(
            f"body vertices must be (T, {body_renderer.num_vertices}, 3) for this body, got {tuple(bv.shape)}"
        )
    f = body_renderer.raster.faces if faces is None else torch.as_tensor(np.asarray(faces)).long()
    with torch.no_grad():
        p = to_body_frame(bv, torch.as_tensor(root_transform, dtype=torch.float32))
        n = vertex_normals(p, f)
        img = body_renderer(torch.cat([encoding.encode(p), encode_normals(n)], -1))
    return {"body_pos": img[:, :, :3], "body_nrm": img[:, :, 3:], "body_mask": body_renderer.mask}


@dataclass
class ClipAttributes:
    """Cached normalised per-vertex attributes of one clip.

    Attributes:
        data: (T, N + S, 6) float32 (memory-mapped): rows [0, N) garment, [N, N+S) body subset; columns
            position (metres, body frame) then unit normal.
        num_garment_vertices: N.
        body_ids: (S,) int64 body vertex ids of the body rows.
    """

    data: np.ndarray
    num_garment_vertices: int
    body_ids: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.data.shape[0])

    def garment(self, frame=slice(None)) -> np.ndarray:
        return self.data[frame, : self.num_garment_vertices]

    def body(self, frame=slice(None)) -> np.ndarray:
        return self.data[frame, self.num_garment_vertices:]


class RenderCache:
    """Rasters, cameras, encoding and per-clip attributes of one dataset at one image size.

    Args:
        dataset: a :class:`~skinfree.data.GarmentDataset` or its folder.
        image_size: square image side in pixels (``render.image_size``; the paper's 256, the CPU config's 64).
        fov_deg, margin: camera framing (see :func:`front_back_cameras`).
        encoding: force this position encoding instead of the dataset's (e.g. the one a model was trained with).
    """

    def __init__(
        self,
        dataset,
        image_size: int = IMAGE_SIZE,
        fov_deg: float = FOV_DEG,
        margin: float = MARGIN,
        encoding: PositionEncoding | None = None,
    ) -> None:
        self.dataset = dataset if isinstance(dataset, GarmentDataset) else GarmentDataset(dataset)
        self.image_size = int(image_size)
        if self.image_size < 4:
            raise SkinfreeError(f"image_size must be at least 4 pixels, got {image_size}")
        self.fov_deg, self.margin = float(fov_deg), float(margin)
        self.dir = self.dataset.root / CACHE_DIR
        self._encoding = encoding
        self._mem: dict = {}

    def __getstate__(self) -> dict:
        # Workers reopen clip memory maps themselves instead of receiving copies of their contents.
        state = dict(self.__dict__)
        state["_mem"] = {k: v for k, v in self._mem.items() if k[0] != "clip"}
        return state

    # -- body -----------------------------------------------------------------------------------
    @property
    def body(self):
        return self.dataset.body()

    def _rest(self, body_shape: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Rest-pose body vertices (V, 3) and root transform (4, 4) for a shape."""
        shape = self.body.default_shape() if body_shape is None else np.asarray(body_shape, np.float32)
        key = ("rest", _shape_key(shape))
        if key not in self._mem:
            out = self.body.forward(torch.zeros(1, len(self.body.bone_names), 3), None, shape)
            self._mem[key] = (out.vertices[0].numpy(), out.root_transform[0].numpy())
        return self._mem[key]

    def rest_body(self, body_shape: np.ndarray | None) -> np.ndarray:
        """(Vb, 3) float32 template body: the rest pose of ``body_shape``, normalised."""
        v, root = self._rest(body_shape)
        return to_body_frame(v, root).astype(np.float32)

    # -- garment template side ------------------------------------------------------------------
    def template_vertices(self, template: str) -> np.ndarray:
        """(N, 3) float32 garment template in the normalised body frame."""
        t = self.dataset.template(template)
        _, root = self._rest(t.body_shape)
        return to_body_frame(t.vertices, root).astype(np.float32)

    def cameras(self, template: str) -> list[Camera]:
        """The front and back cameras framing ``template``."""
        return front_back_cameras(self.template_vertices(template), self.image_size, self.fov_deg, self.margin)

    def _raster(self, path: Path, vertices: np.ndarray, faces: np.ndarray, cams: list[Camera], name: str):
        fp = mesh_fingerprint(vertices, faces, [c.to_dict() for c in cams])
        if ("raster", path, fp) in self._mem:
            return self._mem[("raster", path, fp)]
        raster = None
        if path.exists():
            try:
                raster = TemplateRaster.load(path)
            except SkinfreeError as e:
                log.warning("rebuilding %s: %s", path, e)
            if raster is not None and raster.fingerprint() != fp:
                raster = None
        if raster is None:
            raster = rasterize_template(vertices, faces, cams, name=name)
            raster.save(path)
        self._mem[("raster", path, fp)] = raster
        return raster

    def garment_raster(self, template: str) -> TemplateRaster:
        """The garment template's raster (``render_cache/<template>_<res>.npz``)."""
        t = self.dataset.template(template)
        return self._raster(
            self.dir / f"{template}_{self.image_size}.npz", self.template_vertices(template), t.faces,
            self.cameras(template), f"garment template {template!r}",
        )

    def body_raster(self, template: str, body_shape: np.ndarray | None) -> TemplateRaster:
        """The template body's raster in the garment cameras of ``template``."""
        shape = self.body.default_shape() if body_shape is None else np.asarray(body_shape, np.float32)
        return self._raster(
            self.dir / f"{template}_{self.image_size}_body_{_shape_key(shape)}.npz", self.rest_body(shape),
            self.body.faces.numpy(), self.cameras(template), f"template body for {template!r}",
        )

    def garment_renderer(self, template: str) -> AttributeRenderer:
        key = ("grend", template)
        if key not in self._mem:
            self._mem[key] = AttributeRenderer(self.garment_raster(template))
        return self._mem[key]

    def body_renderer(self, template: str, body_shape: np.ndarray | None) -> AttributeRenderer:
        shape = self.body.default_shape() if body_shape is None else np.asarray(body_shape, np.float32)
        key = ("brend", template, _shape_key(shape))
        if key not in self._mem:
            self._mem[key] = AttributeRenderer(self.body_raster(template, shape))
        return self._mem[key]

    def body_subset(self, template: str, body_shape: np.ndarray | None) -> np.ndarray:
        """(S,) body vertex ids the template's body images can use (see :func:`body_vertex_subset`)."""
        shape = self.body.default_shape() if body_shape is None else np.asarray(body_shape, np.float32)
        key = ("bsub", template, _shape_key(shape))
        if key not in self._mem:
            self._mem[key] = body_vertex_subset(self.rest_body(shape), self.body.faces, self.cameras(template))
        return self._mem[key]

    def garment_bone_weight(self, template: str, body_shape: np.ndarray | None) -> torch.Tensor:
        """(V, 1, H, W) per body-image pixel, the share of its skinning on the bones that carry the garment
        (nearest-body-vertex skinning of the template, :func:`~skinfree.body.skinning.garment_bones`): 1 on the
        torso under a dress, 0 on the forearms and hands beside it, 0 outside the body."""
        shape = self.body.default_shape() if body_shape is None else np.asarray(body_shape, np.float32)
        key = ("gbw", template, _shape_key(shape))
        if key not in self._mem:
            self._mem[key] = self._bone_share(template, shape, self._garment_bones(template))
        return self._mem[key]

    def _garment_bones(self, template: str) -> np.ndarray:
        """(K,) the bones that carry the garment, by its nearest-body-vertex skinning."""
        from skinfree.body.skinning import garment_bones, nearest_skinning_weights

        body, t = self.body, self.dataset.template(template)
        w = nearest_skinning_weights(self.template_vertices(template), self.rest_body(t.body_shape),
                                     body.skinning_weights)
        return garment_bones(w, getattr(body, "bone_parents", None))

    def _bone_share(self, template: str, shape: np.ndarray, bones: np.ndarray) -> torch.Tensor:
        """(V, 1, H, W) each body-image pixel's share of skinning on ``bones``, clamped to [0, 1]."""
        share = self.body.skinning_weights[:, torch.from_numpy(np.asarray(bones))].sum(1, keepdim=True).float()
        with torch.no_grad():
            return self.body_renderer(template, shape)(share)[0].clamp(0, 1)

    def template_images(self, template: str) -> dict[str, torch.Tensor]:
        """``template_pos``, ``template_nrm`` (V, 3, H, W) and ``mask`` (V, 1, H, W) of the rest garment."""
        key = ("timg", template)
        if key not in self._mem:
            v = torch.from_numpy(self.template_vertices(template))
            n = vertex_normals(v, self.dataset.template(template).faces)
            rend = self.garment_renderer(template)
            with torch.no_grad():
                img = rend(torch.cat([self.encoding().encode(v), encode_normals(n)], -1))[0]
            self._mem[key] = {"template_pos": img[:, :3], "template_nrm": img[:, 3:], "mask": rend.mask}
        return self._mem[key]

    # -- per-clip attributes --------------------------------------------------------------------
    def _clip_meta_expected(self, cid: str) -> dict:
        st = self.dataset.clip_path(cid).stat()
        return {
            "version": CLIP_CACHE_VERSION,
            "clip_size": st.st_size,
            "clip_mtime_ns": st.st_mtime_ns,
            "fov_deg": self.fov_deg,
            "margin": self.margin,
        }

    def clip_attributes(self, cid: str) -> ClipAttributes:
        """Normalised garment and body attributes of a clip (built and cached on first use)."""
        key = ("clip", cid)
        if key in self._mem:
            return self._mem[key]
        cdir = self.dir / "clips"
        npy, meta_path = cdir / f"{cid}.npy", cdir / f"{cid}.json"
        if not self.dataset.clip_path(cid).exists():
            self.dataset.load_clip(cid)  # raises the dataset's one-line error
        want = self._clip_meta_expected(cid)
        attrs = None
        if meta_path.exists() and npy.exists():
            try:
                meta = read_json(meta_path)
                if all(meta.get(k) == v for k, v in want.items()):
                    data = np.load(npy, mmap_mode="r")
                    ids = np.asarray(meta["body_ids"], dtype=np.int64)
                    n = int(meta["num_garment_vertices"])
                    if data.ndim == 3 and data.shape[1:] == (n + len(ids), 6) and data.shape[0] == meta["num_frames"]:
                        attrs = ClipAttributes(data, n, ids)
            except (SkinfreeError, ValueError, OSError, KeyError) as e:
                log.warning("rebuilding the render cache of clip %s: %s", cid, e)
        if attrs is None:
            attrs = self._build_clip(cid, npy, meta_path, want)
        self._mem[key] = attrs
        return attrs

    def _build_clip(self, cid: str, npy: Path, meta_path: Path, meta: dict) -> ClipAttributes:
        clip = self.dataset.load_clip(cid)
        tmpl = self.dataset.template(clip.template)
        g = clip.garment_vertices
        if g.ndim != 3 or g.shape[1:] != (tmpl.num_vertices, 3):
            raise SkinfreeError(
                f"clip {cid!r}: garment frames have {g.shape[1] if g.ndim == 3 else '?'} vertices but template "
                f"{tmpl.name!r} has {tmpl.num_vertices}"
            )
        bad = ~np.isfinite(g).all(axis=(1, 2))
        if bad.any():
            raise SkinfreeError(f"clip {cid!r}: frame {int(np.argmax(bad))} holds non-finite garment vertices "
                                f"({int(bad.sum())} bad frames)")
        out = self.dataset.pose_body(clip)
        root = out.root_transform
        gp = to_body_frame(torch.from_numpy(g), root)
        gn = vertex_normals(gp, tmpl.faces)
        bp = to_body_frame(out.vertices, root)
        bn = vertex_normals(bp, self.body.faces)
        ids = self.body_subset(clip.template, clip.body_shape)
        data = torch.cat(
            [torch.cat([gp, gn], -1), torch.cat([bp[:, ids], bn[:, ids]], -1)], 1
        ).numpy().astype(np.float32)
        with atomic_path(npy) as tmp:
            np.save(tmp, data)
        meta = dict(meta, template=clip.template, shape_id=clip.shape_id, num_frames=int(data.shape[0]),
                    num_garment_vertices=int(g.shape[1]), body_ids=ids.tolist(),
                    body_shape=np.asarray(clip.body_shape, np.float32).tolist())
        atomic_write_json(meta_path, meta)
        return ClipAttributes(np.load(npy, mmap_mode="r"), int(g.shape[1]), ids)

    def clip_info(self, cid: str) -> dict:
        """The cached clip's metadata (template, shape_id, num_frames, body_shape...)."""
        self.clip_attributes(cid)
        return read_json(self.dir / "clips" / f"{cid}.json")

    # -- encoding -------------------------------------------------------------------------------
    def encoding(self, template: str | None = None) -> PositionEncoding:
        """The dataset's position encoding (one for every template and the body; ``template`` is ignored).

        Computed from every finished train clip (normalised garment vertices, and body vertices the body
        rasters can use), the templates and the template bodies, padded by 5 % and isotropic; stored in
        ``render_cache/encoding.json``. Recomputed, with a warning, if the set of finished train clips has
        changed since — trainers should save :meth:`PositionEncoding.to_dict` with their checkpoint.
        """
        if self._encoding is not None:
            return self._encoding
        path = self.dir / "encoding.json"
        train = self.dataset.clip_ids(split="train")
        if path.exists():
            d = read_json(path)
            if d.get("format") == ENCODING_FORMAT and d.get("train_clips") == train and \
                    d.get("fov_deg") == self.fov_deg and d.get("margin_camera") == self.margin:
                self._encoding = PositionEncoding.from_dict(d["position"])
                return self._encoding
            warnings.warn(f"{path}: the finished train clips or camera framing changed; recomputing the position "
                          "encoding (models trained with the old one need it passed explicitly)", stacklevel=2)
        if not train:
            raise SkinfreeError(f"dataset {self.dataset.root} has no finished train clip to compute the "
                                "position encoding from")
        chunks = []
        for name in self.dataset.template_names:
            if self.dataset.clip_ids(template=name):
                chunks.append(self.template_vertices(name))
        for cid in train:
            a = self.clip_attributes(cid)
            info = read_json(self.dir / "clips" / f"{cid}.json")
            chunks += [a.garment()[..., :3].reshape(-1, 3), a.body()[..., :3].reshape(-1, 3),
                       self.rest_body(np.asarray(info["body_shape"], np.float32))[a.body_ids]]
        enc = PositionEncoding.from_vertices(chunks, margin=0.05, isotropic=True)
        atomic_write_json(path, {
            "format": ENCODING_FORMAT, "version": 1, "position": enc.to_dict(),
            "normal": "rgb = (n + 1) / 2", "frame": "body (root transform removed)", "isotropic": True,
            "margin": 0.05, "train_clips": train, "fov_deg": self.fov_deg, "margin_camera": self.margin,
        })
        self._encoding = enc
        return enc

    # -- images ---------------------------------------------------------------------------------
    def frame_images(self, cid: str, frame: int) -> dict:
        """Every image of one frame (the :class:`FrameImageDataset` item)."""
        a = self.clip_attributes(cid)
        if not 0 <= int(frame) < a.num_frames:
            raise SkinfreeError(f"clip {cid!r} has frames 0..{a.num_frames - 1}, not {frame}")
        frame = int(frame)
        info = self._clip_info_mem(cid)
        template, shape = info["template"], np.asarray(info["body_shape"], np.float32)
        enc = self.encoding()
        timg = self.template_images(template)
        grend = self.garment_renderer(template)
        brend = self.body_renderer(template, shape)
        g = torch.from_numpy(np.array(a.garment(frame)))
        with torch.no_grad():
            tg = grend(torch.cat([enc.encode(g[:, :3]), encode_normals(g[:, 3:])], -1))[0]
        bd = self._body_frame(cid, frame)
        return {
            "template_pos": timg["template_pos"], "template_nrm": timg["template_nrm"],
            "body_pos": bd[:, :3].contiguous(), "body_nrm": bd[:, 3:].contiguous(),
            "target_pos": tg[:, :3].contiguous(), "target_nrm": tg[:, 3:].contiguous(),
            "mask": timg["mask"], "body_mask": brend.mask,
            "template": template, "clip_id": cid, "frame": frame, "shape_id": info["shape_id"],
        }

    def body_pos(self, cid: str, frame: int) -> torch.Tensor:
        """(V, 3, H, W) the posed-body position image of one frame (as in :meth:`frame_images`)."""
        return self._body_frame(cid, int(frame))[:, :3].contiguous()

    def body_pos_history(self, cid: str, frame: int, lags: Sequence[int]) -> torch.Tensor:
        """(L, V, 3, H, W) :meth:`body_pos` of the frames ``lags`` before ``frame`` (frame 0 where a lag reaches
        before it): the ``body_pos_history`` of a frame item."""
        return torch.stack([self.body_pos(cid, max(0, int(frame) - lag)) for lag in lags])

    def _body_frame(self, cid: str, frame: int) -> torch.Tensor:
        """(V, 6, H, W) encoded body positions and normals of one frame."""
        a = self.clip_attributes(cid)
        info = self._clip_info_mem(cid)
        brend = self.body_renderer(info["template"], np.asarray(info["body_shape"], np.float32))
        enc = self.encoding()
        b = torch.from_numpy(np.array(a.body(frame)))
        full = torch.zeros(brend.num_vertices, 6)
        full[torch.from_numpy(a.body_ids)] = torch.cat([enc.encode(b[:, :3]), encode_normals(b[:, 3:])], -1)
        with torch.no_grad():
            return brend(full)[0]

    def _clip_info_mem(self, cid: str) -> dict:
        key = ("cinfo", cid)
        if key not in self._mem:
            self._mem[key] = self.clip_info(cid)
        return self._mem[key]

    def render_body_images(self, body_vertices, root_transform, template: str, body_shape=None) -> dict:
        """Body images of a new motion: see :func:`render_body_images` (``body_shape`` None = average)."""
        return render_body_images(body_vertices, root_transform, self.body_renderer(template, body_shape),
                                  self.encoding(), self.body.faces)


class ClipFrames(torch.utils.data.Dataset):
    """Items indexed by (clip id, frame) pairs: subclasses fill ``index`` and implement :meth:`frame`."""

    index: list[tuple[str, int]]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        return self.frame(*self.index[i])

    def frame(self, clip_id: str, k: int) -> dict:
        """The item of frame ``k`` of clip ``clip_id``."""
        raise NotImplementedError


class FrameImageDataset(ClipFrames):
    """One item per frame of the finished clips of a split: template, body and target images.

    Each item is a dict of ``template_pos``, ``template_nrm``, ``body_pos``, ``body_nrm``, ``target_pos``,
    ``target_nrm``: (V, 3, H, W) float32 RGB encodings in [0, 1] (positions through the dataset's
    :class:`PositionEncoding`, normals as (n + 1) / 2, both in the normalised body frame; zero outside the
    silhouettes); ``mask`` (V, 1, H, W) float garment template silhouette; ``body_mask`` (V, 1, H, W) template
    body silhouette; and ``template`` (str), ``clip_id`` (str), ``shape_id`` (str), ``frame`` (int).
    Views are ``[front, back]``.

    Args:
        dataset: a :class:`~skinfree.data.GarmentDataset` or its folder.
        split: ``"train"``, ``"val"``, ``"test"`` or None for every finished clip.
        image_size: square image side in pixels (see :class:`RenderCache`).
        templates: only clips of these templates.
        clip_ids: only these clips (overrides ``split`` and ``templates``).
        fov_deg, margin, encoding: see :class:`RenderCache`.
        history: lags in frames: each item also holds ``body_pos_history`` (L, V, 3, H, W), the body position
            images that many frames before (the clip's first frame where there are fewer).
    """

    def __init__(
        self,
        dataset,
        split: str | None = "train",
        image_size: int = IMAGE_SIZE,
        templates: list[str] | None = None,
        clip_ids: list[str] | None = None,
        fov_deg: float = FOV_DEG,
        margin: float = MARGIN,
        encoding: PositionEncoding | None = None,
        history: Sequence[int] = (),
    ) -> None:
        self.history = tuple(int(lag) for lag in history)
        if any(lag < 1 for lag in self.history):
            raise SkinfreeError(f"history lags must be >= 1 frame, got {list(self.history)}")
        self.cache = RenderCache(dataset, image_size, fov_deg, margin, encoding)
        ds = self.cache.dataset
        if split not in (None, "train", "val", "test"):
            raise SkinfreeError(f"split must be 'train', 'val', 'test' or None, got {split!r}")
        if clip_ids is None:
            clip_ids = [c for c in ds.clip_ids(split=split)
                        if templates is None or ds.planned_clips[c]["template"] in templates]
        if not clip_ids:
            raise SkinfreeError(f"dataset {ds.root} has no finished clips for split={split!r}, templates={templates}")
        self.clip_ids = list(clip_ids)
        self.index: list[tuple[str, int]] = []
        for cid in self.clip_ids:
            t = self.cache.clip_attributes(cid).num_frames
            self.index += [(cid, k) for k in range(t)]
        # Build every raster and renderer now: errors surface here, and DataLoader workers inherit them.
        self.cache.encoding()
        for cid in self.clip_ids:
            info = self.cache._clip_info_mem(cid)
            self.cache.template_images(info["template"])
            self.cache.body_renderer(info["template"], np.asarray(info["body_shape"], np.float32))

    @property
    def image_size(self) -> int:
        return self.cache.image_size

    @property
    def templates(self) -> list[str]:
        return sorted({self.cache._clip_info_mem(c)["template"] for c in self.clip_ids})

    def garment_bone_weight(self, template: str) -> torch.Tensor:
        """(V, 1, H, W) :meth:`RenderCache.garment_bone_weight` of ``template`` on the body raster of its first clip
        here (a garment's clips may differ in shape)."""
        info = next(i for i in map(self.cache.clip_info, self.clip_ids) if i["template"] == template)
        return self.cache.garment_bone_weight(template, np.asarray(info["body_shape"], np.float32))

    def frame(self, clip_id: str, k: int) -> dict:
        item = self.cache.frame_images(clip_id, k)
        if self.history:
            item["body_pos_history"] = self.cache.body_pos_history(clip_id, k, self.history)
        return item

    def encoding(self, template: str | None = None) -> PositionEncoding:
        """The position encoding that decodes this dataset's position images (shared by all templates)."""
        return self.cache.encoding(template)

    def raster(self, template: str) -> TemplateRaster:
        """The garment template raster (for fusion and prediction)."""
        return self.cache.garment_raster(template)

    def renderer(self, template: str) -> AttributeRenderer:
        return self.cache.garment_renderer(template)

    def body_raster(self, template: str, body_shape=None) -> TemplateRaster:
        return self.cache.body_raster(template, body_shape)

    def render_body_images(self, body_vertices, root_transform, template: str, body_shape=None) -> dict:
        """Body images for a new motion (see :func:`render_body_images`)."""
        return self.cache.render_body_images(body_vertices, root_transform, template, body_shape)
