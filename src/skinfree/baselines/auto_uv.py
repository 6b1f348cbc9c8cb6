"""Auto-UV: the same image transfer on automatically generated UV atlases (xatlas) instead of front/back views.

The garment template and the body near it (the body vertices the front/back garment cameras can see) are
each cut into charts and packed into one square atlas by xatlas; every texel of a chart is a fixed
barycentric mix of three vertices of its triangle, exactly like a pixel of a camera view. So an atlas is a
one-view :class:`~skinfree.render.raster.TemplateRaster` (:class:`UVRaster`) and the renderer, the
networks, the trainer and the fusion run on it unchanged; only the per-vertex readout taps are taken at each
vertex's texel instead of its projection. Images keep the position / normal encodings of our method (body
frame, the dataset's :class:`PositionEncoding`).

Needs the ``xatlas`` package (PyPI; ``pip install xatlas``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from skinfree.baselines.image_base import ImageBaseline, render_pair
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.geometry.frames import from_body_frame, to_body_frame
from skinfree.geometry.mesh import vertex_normals
from skinfree.render.cameras import Camera
from skinfree.render.raster import TemplateRaster, rasterize_template
from skinfree.render.renderer import AttributeRenderer


@dataclass
class UVRaster(TemplateRaster):
    """A one-view raster of a mesh's UV atlas.

    Extra attributes:
        vertex_uv: (N, 2) float64 texel coordinates (u = column, v = row, pixel centres at +0.5) of one
            atlas copy of each vertex, NaN for vertices not in the atlas.
        vertex_chart: (N,) int64 chart of that copy (-1: none); face_chart: (F,) chart of each face (-1).
    """

    vertex_uv: torch.Tensor | None = None
    vertex_chart: torch.Tensor | None = None
    face_chart: torch.Tensor | None = None

    @cached_property
    def _taps(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        # Bilinear taps at each vertex's texel, over covered texels of its own chart (a texel across a
        # seam belongs to another chart and shows another part of the surface).
        n = self.num_vertices
        _, h, w = self.pix_to_face.shape
        uv = self.vertex_uv.to(torch.float64)
        have = torch.isfinite(uv).all(1)
        x, y = uv[:, 0].nan_to_num(0) - 0.5, uv[:, 1].nan_to_num(0) - 0.5
        j0, i0 = torch.floor(x), torch.floor(y)
        a, b = x - j0, y - i0
        jj = torch.stack([j0, j0 + 1, j0, j0 + 1], 1).to(torch.int64)
        ii = torch.stack([i0, i0, i0 + 1, i0 + 1], 1).to(torch.int64)
        bw = torch.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b], 1)
        inside = (jj >= 0) & (jj < w) & (ii >= 0) & (ii < h) & have[:, None]
        pix = ii.clamp(0, h - 1) * w + jj.clamp(0, w - 1)
        f = self.pix_to_face[0].reshape(-1)[pix]
        chart = torch.where(f >= 0, self.face_chart[f.clamp_min(0)], torch.full_like(f, -2))
        ok = inside & (chart == self.vertex_chart[:, None])
        raw = bw * ok
        cov = raw.sum(1)
        taps = torch.where(ok, pix, torch.zeros_like(pix))[None]
        tap_w = (raw / cov.clamp_min(1e-12)[:, None]).to(torch.float32)[None]
        return taps, tap_w, cov.to(torch.float32)[None].reshape(1, n)


def _uv_camera(size: int) -> Camera:
    # texel (u, v) sits at (u, v, 1) in front of a unit camera: depth 1 everywhere, so the rasteriser's
    # perspective-correct barycentrics are the affine UV barycentrics
    return Camera(np.diag([1.0, 1.0, 1.0]), np.eye(4), size, size, "uv")


def build_uv_raster(vertices: np.ndarray, faces: np.ndarray, num_vertices: int, vertex_ids: np.ndarray | None,
                    size: int, padding: int = 1, name: str = "mesh") -> UVRaster:
    """Atlas a mesh with xatlas and rasterise the atlas at ``size`` x ``size``.

    Args:
        vertices: (M, 3) the mesh to atlas (e.g. a sub-mesh), metres.
        faces: (F, 3) its triangles, indices into ``vertices``.
        num_vertices: N, the vertex count of the topology attributes are given for.
        vertex_ids: (M,) id in that topology of each mesh vertex (None: the identity, M = N).
        size: atlas side in texels (the networks' image size).

    Returns:
        A :class:`UVRaster` over the faces ``vertex_ids[faces]``; the raster's ``vertices`` hold the
        topology's positions where known (others zero).
    """
    try:
        import xatlas
    except ImportError:
        raise SkinfreeError("the auto_uv baseline needs the xatlas package (pip install xatlas)") from None
    v = np.ascontiguousarray(vertices, np.float32)
    f = np.ascontiguousarray(faces, np.int64)
    ids = np.arange(len(v)) if vertex_ids is None else np.asarray(vertex_ids, np.int64)
    atlas = xatlas.Atlas()
    atlas.add_mesh(v, f.astype(np.uint32))
    po = xatlas.PackOptions()
    po.resolution, po.padding = int(size), int(padding)
    atlas.generate(pack_options=po)
    if atlas.atlas_count != 1:
        raise SkinfreeError(f"xatlas split {name} into {atlas.atlas_count} atlases at {size} px; use larger images")
    vmap, idx, uvs = atlas[0]
    vmap, idx = np.asarray(vmap, np.int64), np.asarray(idx, np.int64)
    if idx.shape != f.shape or not (vmap[idx] == f).all():
        raise SkinfreeError("xatlas reordered the faces of the mesh (unexpected version?)")
    charts = np.asarray(atlas.get_mesh_vertex_assignment(0)[1], np.int64)
    s = min(1.0, size / atlas.width, size / atlas.height)
    tex = np.asarray(uvs, np.float64) * np.array([atlas.width, atlas.height]) * s
    split = np.concatenate([tex, np.ones((len(tex), 1))], 1)  # (u, v, 1): see _uv_camera
    import warnings

    with warnings.catch_warnings():  # sub-texel triangles are expected at small sizes
        warnings.simplefilter("ignore")
        r = rasterize_template(split, idx, [_uv_camera(size)], name=f"{name} UV atlas")
    n = int(num_vertices)
    vertex_uv = torch.full((n, 2), float("nan"), dtype=torch.float64)
    vertex_chart = torch.full((n,), -1, dtype=torch.int64)
    first = np.unique(vmap, return_index=True)[1]  # one atlas copy per mesh vertex
    vertex_uv[ids[vmap[first]]] = torch.from_numpy(tex[first])
    vertex_chart[ids[vmap[first]]] = torch.from_numpy(charts[first])
    pos = torch.zeros(n, 3)
    pos[ids] = torch.from_numpy(v)
    return UVRaster(r.pix_to_face, r.bary, r.cameras, n, torch.from_numpy(ids[f]), pos,
                    {"fingerprint": r.fingerprint(), "charts": int(atlas.chart_count),
                     "utilization": float(atlas.utilization)},
                    vertex_uv, vertex_chart, torch.from_numpy(charts[idx[:, 0]]))


def uv_raster_buffers(r: UVRaster, prefix: str) -> dict[str, torch.Tensor]:
    return {f"{prefix}_pix_to_face": r.pix_to_face, f"{prefix}_bary": r.bary, f"{prefix}_faces": r.faces,
            f"{prefix}_vertices": r.vertices, f"{prefix}_vertex_uv": r.vertex_uv,
            f"{prefix}_vertex_chart": r.vertex_chart, f"{prefix}_face_chart": r.face_chart}


def uv_raster_from_buffers(b: dict[str, torch.Tensor], prefix: str) -> UVRaster:
    g = lambda k: b[f"{prefix}_{k}"]  # noqa: E731
    size = int(g("pix_to_face").shape[-1])
    return UVRaster(g("pix_to_face"), g("bary"), [_uv_camera(size)], int(g("vertices").shape[0]), g("faces"),
                    g("vertices"), {}, g("vertex_uv"), g("vertex_chart"), g("face_chart"))


class AutoUVBaseline(ImageBaseline):
    """Image transfer on xatlas UV atlases of the garment and of the body near it."""

    name = "auto_uv"

    def _prepare(self, dataset: GarmentDataset, template: str) -> None:
        if "uvg_pix_to_face" in self.buffers:
            self.uv_garment = uv_raster_from_buffers(self.buffers, "uvg")
            self.uv_body = uv_raster_from_buffers(self.buffers, "uvb")
        else:
            size = self.cache.image_size
            tv = self.cache.template_vertices(template)
            self.uv_garment = build_uv_raster(tv, self.template.faces, len(tv), None, size, name=f"garment {template!r}")
            shape = self.template.body_shape
            ids = self.cache.body_subset(template, shape)
            bf = self.body.faces.numpy()
            inside = np.zeros(self.body.num_vertices, bool)
            inside[ids] = True
            sub_f = bf[inside[bf].all(1)]
            used = np.unique(sub_f)
            remap = np.full(self.body.num_vertices, -1, np.int64)
            remap[used] = np.arange(len(used))
            rest = self.cache.rest_body(shape)
            self.uv_body = build_uv_raster(rest[used], remap[sub_f], self.body.num_vertices, used, size,
                                           name="body near the garment")
        self.g_render = AttributeRenderer(self.uv_garment)
        self.b_render = AttributeRenderer(self.uv_body)
        self.faces = torch.from_numpy(self.template.faces)
        self._timg: tuple[torch.Tensor, torch.Tensor] | None = None

    def _extra_buffers(self) -> dict[str, torch.Tensor]:
        return {**uv_raster_buffers(self.uv_garment, "uvg"), **uv_raster_buffers(self.uv_body, "uvb")}

    def raster(self):
        return self.uv_garment

    def _template_images(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self._timg is None:
            p = torch.from_numpy(self.cache.template_vertices(self.template.name))[None]
            pos, nrm = render_pair(self.g_render, p, None, self.faces, self.enc)
            self._timg = (pos[0], nrm[0])
        return self._timg

    def _body_images(self, p: torch.Tensor, n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Body images (B, 1, 3, H, W) from full-body positions / normals (B, V, 3) in the body frame."""
        return render_pair(self.b_render, p, n, None, self.enc)

    def _item(self, cid: str, k: int) -> dict:
        a = self.cache.clip_attributes(cid)
        g = torch.from_numpy(np.array(a.garment(k)))
        b = torch.from_numpy(np.array(a.body(k)))
        full = torch.zeros(self.body.num_vertices, 6)
        full[:, 5] = 1.0  # a valid normal where the attributes are unused
        full[torch.from_numpy(a.body_ids)] = b
        tpos, tnrm = self._template_images()
        bpos, bnrm = self._body_images(full[None, :, :3], full[None, :, 3:])
        gpos, gnrm = render_pair(self.g_render, g[None, :, :3], g[None, :, 3:], None, self.enc)
        return {"template_pos": tpos, "template_nrm": tnrm, "body_pos": bpos[0], "body_nrm": bnrm[0],
                "target_pos": gpos[0], "target_nrm": gnrm[0], "mask": self.g_render.mask,
                "body_mask": self.b_render.mask, "template": self.template.name, "clip_id": cid, "frame": k}

    def _predict_frames(self, bo, shape: np.ndarray, history: torch.Tensor | None = None) -> np.ndarray:
        body_bf = to_body_frame(bo.vertices, bo.root_transform)
        bpos, bnrm = self._body_images(body_bf, vertex_normals(body_bf, self.body.faces))
        tpos, tnrm = self._template_images()
        img = self.transfer({"pos": tpos, "nrm": tnrm}, {"pos": bpos, "nrm": bnrm})
        v = self.fuse(img, body_bf)
        return from_body_frame(v, bo.root_transform).numpy()
