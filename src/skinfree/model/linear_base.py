"""A closed-form global base for the transfer networks (``model.base: ridge``; beyond the paper).

The paper's network outputs ``template + decoder(tokens)``: the decoder must build the whole pose
displacement from 8x8 or 16x16 tokens. Measured on the demo data, a ridge regression from a few principal
components of the posed-body image to the garment image (both views at once) is far closer to the target
than the template (held-out dance, through fusion: 7.5 mm against 23.6 mm for the template and 20.9 mm for
the network after the demo's training). With this base the network outputs ``ridge(body) + decoder(tokens)``
and learns what the linear map misses; the decoder starts at zero, so an untrained network is the ridge.

The ridge is fitted once per garment, before training, on the training frames:
``Z = (X - mean_x) B`` with ``B`` the first ``k`` right singular vectors of the centred body images
``X`` (frames x covered body pixels), then ``W = (Z^T Z + lambda s I)^-1 Z^T (Y - mean_y)`` with ``Y`` the
target images at the covered garment pixels and ``s`` the mean component variance. Everything lives in
the images' own encoding ([0, 1] RGB), so it serves positions and normals alike.

With ``anchor`` (``model.base_anchor``) the ridge maps the body image to the residual over a pixel-aligned
anchor instead of to the image itself: each garment pixel follows a posed-body pixel of the same view (its
own where the rest body covers it, else the nearest covered one, ``fill``) plus its mean training offset to
the garment. The anchor moves with the body locally, so poses far from the training set do not swing the
whole map. Benchmark held-out frames, mean per-pixel position error in mm, procedural / mocap, ridge on
the image -> ridge over the anchor: pants 26.6 / 79.1 -> 24.1 / 47.8, t-shirt 18.1 / 31.4 -> 16.0 / 20.6,
skirt 21.7 / 38.1 -> 21.4 / 38.3. Without ``fill`` uncovered pixels (32 % of the pants') follow the
template plus its mean offset instead, and cannot follow a lifted leg (pants mocap 60.7).

With ``anchor_gain`` w (``model.base_anchor_gain``, 0-1) a garment pixel follows its body pixel by the factor
``1 + w (g - 1)`` instead of one for one, ``g`` being the least-squares factor of its training frames, per pixel
and channel (a hem moves less than the thigh it hangs in front of). The factor is linear in the body pixel, so
it extrapolates the way the anchor does. Leave-one-clip-out validation on the benchmark's training clips
(``experiments/kernel_cv.py --history 3 9 --anchor-gains 0 0.25 0.5 0.75 1``, the CPU default's kernel)
picks 0.5: dress 21.35 / 21.13 / 21.02 / 21.03 / 21.16 mm, skirt 17.24 / 17.13 / 17.06 / 17.05. On the test
frames, procedural / mocap, w = 0 -> 0.5: dress 30.21 / 48.20 -> 29.70 / 47.01, skirt 20.31 / 37.62 -> 20.20 /
35.50. On tight garments validation is flat (t-shirt 8.25 / 8.19 / 8.19 / 8.24 / 8.35, pants 17.12 / 17.09 /
17.09 / 17.14 / 17.21) while their mocap error rises with w (t-shirt 19.97 -> 20.82 at 0.5): a pixel on the skin
follows it one for one, and a fitted factor there is noise. So with ``gain_loose_only``
(``model.base_anchor_gain_loose_only``, the CPU default) only loose garments get the gain.

With ``kernel`` (``model.base_kernel``) the map from the components ``z`` is a kernel ridge instead of a linear
one: kernel ``z z'^T + c exp(-|z - z'|^2 / (width m))``, with ``m`` the median squared distance between
training frames and ``c = kernel`` times the mean of ``z z^T``'s diagonal. The linear part still extrapolates
as before; the Gaussian part adds what the linear map misses near the training poses and fades to zero far
from them. Solved in closed form on the training frames (dual ridge, same damping), so it adds no training
step. Its outputs are kept in the ``kernel_rank`` main directions of its fitted outputs (128: the same error
as all to 0.01 mm, files 3-5x smaller). Benchmark held-out frames, mean
image error in mm, procedural / mocap, anchored linear -> kernel 10 at width 0.5: pants 24.1 / 47.8 -> 21.1 /
45.7, t-shirt 16.0 / 20.6 -> 14.7 / 19.7, skirt 21.4 / 38.3 -> 21.1 / 37.5, dress 30.8 / 48.9 -> 30.7 / 48.3.

With ``history`` (``model.base_history``, lags in frames) the Gaussian part compares the components and their
changes since those earlier frames, so one pose reached while rising and while falling can map to different
garments (a skirt lags behind the legs). The linear part keeps to the current frame. Benchmark test frames
(``experiments/kernel_cv.py --history 3 9``), mean image error in mm, all test clips, without -> with:
dress 38.2 -> 37.4, skirt 27.9 -> 27.2, pants 31.5 -> 30.6, t-shirt 16.9 -> 16.7.

With ``garment_bones`` (``model.base_garment_bones``) each body pixel counts in the components by the share of
its skinning on the bones that carry the garment (its nearest-body-vertex skinning), so the forearms and hands
beside a dress no longer steer it. They are a fifth of the dress's body pixels and the larger part of their
variance, and real motion capture holds its arms in ways no training clip does: the held-out CMU walk's nearest
training frame by body image differs most in the forearms and wrists (45-51 degrees). The anchor is unchanged.
Benchmark dress, test image error in mm, procedural / mocap: 29.22 / 42.89 -> 28.29 / 40.86; RMSE through the
networks and fusion: 46.84 -> 45.20 (docs/findings.md, "Weighing the body pixels by the garment's bones", with its validation on
held-out groups of training clips; the ablation ``no_garment_bones`` since it became the CPU default).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Iterable

import torch
from torch import nn

from skinfree.errors import SkinfreeError

if TYPE_CHECKING:
    from skinfree.model.config import ModelConfig

_FIELDS = ("x_index", "y_index", "mean_x", "basis", "weight", "mean_y", "anchor_mask", "anchor_const",
           "anchor_index", "kernel_points", "kernel_alpha", "kernel_scale", "kernel_out", "kernel_lags")
# the dual solve is (T x T): past this many training frames an even subset of them is used
KERNEL_MAX_FRAMES = 4096


def _rbf(z: torch.Tensor, points: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """(B, T) Gaussian kernel ``exp(-|z - p|^2 * scale)`` of components (B, k) against points (T, k)."""
    return torch.exp(-torch.cdist(z, points.to(z.dtype)).square() * scale.to(z.dtype))


def kernel_features(z: torch.Tensor, lagged: list[torch.Tensor]) -> torch.Tensor:
    """(B, k (1 + L)) what the Gaussian part compares: components ``z`` (B, k) and their changes since each
    of L earlier frames, ``z - z_lag`` for ``lagged`` (L of (B, k))."""
    return torch.cat([z, *(z - zl for zl in lagged)], 1) if lagged else z


def earlier_frames(images: torch.Tensor, frames: torch.Tensor, lags: Iterable[int]) -> torch.Tensor:
    """(F, L, ...) ``images[frames - lag]`` of consecutive frames ``images`` (T, ...) for each of the L ``lags``,
    frame 0 where a lag reaches before it (as training items are built)."""
    return torch.stack([images[(frames - lag).clamp(min=0)] for lag in lags], 1)


def takes_history(modality: str) -> bool:
    """Whether ``model.base_history`` reaches the base of this modality: positions only, like the anchor."""
    return modality == "pos"


def anchors(modality: str) -> bool:
    """Whether ``model.base_anchor`` anchors the base of this modality: positions only (a position image is
    the body's position plus an offset; the normal base stays the plain ridge)."""
    return modality == "pos"


def nearest_covered(covered: torch.Tensor) -> torch.Tensor:
    """(V, H, W) flat index into V*H*W of the nearest covered pixel of the same view (Euclidean, in pixels;
    a covered pixel maps to itself), for a (V, H, W) bool cover; -1 in a view with no covered pixel."""
    from scipy import ndimage

    v, h, w = covered.shape
    out = torch.full((v, h, w), -1, dtype=torch.long)
    for k in range(v):
        c = covered[k].cpu().numpy()
        if c.any():
            _, (iy, ix) = ndimage.distance_transform_edt(~c, return_indices=True)
            out[k] = torch.from_numpy(k * h * w + iy * w + ix)
    return out


def _median_scale(zk: torch.Tensor, width: float) -> torch.Tensor:
    """() the Gaussian's inverse width: 1 / (``width`` times the median squared distance between the rows of
    ``zk`` (T, d))."""
    d2 = torch.cdist(zk, zk).square()
    med = float(d2[d2 > 0].median()) if bool((d2 > 0).any()) else 1.0
    return torch.tensor(1.0 / (width * med), dtype=zk.dtype)


class RidgeBase(nn.Module):
    """Per-garment ridge maps from body images (B, V, 3, H, W) to garment images (B, V, 3, H, W).

    Buffers ``<garment>__<field>`` (fields: ``x_index`` (Dx,) / ``y_index`` (Dy,) flat indices of the
    covered body / garment pixels into V*3*H*W, ``mean_x`` (Dx,), ``basis`` (Dx, k), ``weight`` (k, Dy),
    ``mean_y`` (Dy,); with ``anchor`` also ``anchor_index`` (Dy,), the flat index of the body pixel each
    garment pixel follows, ``anchor_mask`` (Dy,), how far it follows it (1; with ``anchor_gain`` a fitted factor
    per pixel and channel; 0 where it has no body pixel), and ``anchor_const`` (Dy,), the anchor being
    ``anchor_mask * body[anchor_index] + anchor_const``; with ``kernel`` also ``kernel_points`` (T, k),
    the training frames' components, ``kernel_alpha`` (T, Dy), their weights, and ``kernel_scale`` (), the
    Gaussian's inverse width; with ``kernel_rank`` r, ``kernel_alpha`` is (T, r) and ``kernel_out`` (r, Dy) maps
    it to the pixels; with ``history``, ``kernel_lags`` (L,) the lags and ``kernel_points`` (T, k (1 + L)) the
    components and their changes since those frames, :func:`kernel_features`) are saved with the network's
    weights. A base saved without ``anchor_index`` (before ``fill``) follows the body pixel at its own index.
    """

    def __init__(self, components: int, lam: float, anchor: bool = False, fill: bool = True,
                 kernel: float = 0.0, kernel_width: float = 0.5, kernel_rank: int = 0,
                 history: Iterable[int] = (), anchor_gain: float = 0.0, gain_loose_only: bool = False,
                 garment_bones: bool = False) -> None:
        super().__init__()
        self.garment_bones = bool(garment_bones)
        if not 0.0 <= anchor_gain <= 1.0:
            raise SkinfreeError(f"the anchor gain blend must be in [0, 1], got {anchor_gain}")
        self.anchor_gain = float(anchor_gain)
        self.gain_loose_only = bool(gain_loose_only)
        self.history = tuple(int(lag) for lag in history)
        self.components = int(components)
        self.lam = float(lam)
        self.anchor = bool(anchor)
        self.fill = bool(fill)
        self.kernel = float(kernel)
        self.kernel_width = float(kernel_width)
        self.kernel_rank = int(kernel_rank)

    @classmethod
    def from_config(cls, cfg: ModelConfig) -> RidgeBase:
        """An unfitted base with the ``model.base_*`` settings of ``cfg``."""
        return cls(cfg.base_components, cfg.base_lambda, cfg.base_anchor, cfg.base_anchor_fill, cfg.base_kernel,
                   cfg.base_kernel_width, cfg.base_kernel_rank, cfg.base_history, cfg.base_anchor_gain,
                   cfg.base_anchor_gain_loose_only, cfg.base_garment_bones)

    @staticmethod
    def _key(garment: str, name: str) -> str:
        if "." in garment or not garment:
            raise SkinfreeError(f"garment name {garment!r} cannot name a ridge base (no dots, not empty)")
        return f"{garment}__{name}"

    @property
    def garments(self) -> list[str]:
        return sorted({k.rsplit("__", 1)[0] for k, _ in self.named_buffers() if k.endswith("__mean_y")})

    def has(self, garment: str) -> bool:
        return hasattr(self, self._key(garment, "mean_y"))

    def prepare(self, state: dict[str, torch.Tensor], prefix: str) -> None:
        """Create empty buffers for the garments a saved state dict holds, so it loads strictly."""
        for k, v in state.items():
            if k.startswith(prefix) and k.rsplit("__", 1)[-1] in _FIELDS:
                name = k[len(prefix):]
                if not hasattr(self, name):
                    self.register_buffer(name, torch.empty(v.shape, dtype=v.dtype))

    def for_modality(self, modality: str) -> "RidgeBase":
        """Keep what this modality's base uses (the anchor, the history and the garment's bones serve positions
        only); returns self."""
        self.anchor = self.anchor and anchors(modality)
        self.garment_bones = self.garment_bones and modality == "pos"
        if not takes_history(modality):
            self.history = ()
        return self

    def uses_history(self) -> bool:
        """Whether :meth:`fit` and :meth:`forward` take the body images of earlier frames."""
        return bool(self.history) and self.kernel > 0

    @torch.no_grad()
    def fit(self, garment: str, body: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
            template: torch.Tensor | None = None, history: torch.Tensor | None = None,
            loose: bool = False, body_weight: torch.Tensor | None = None) -> dict[str, float]:
        """Fit one garment.

        Args:
            body: (T, V, 3, H, W) posed-body images of the training frames, encoded.
            history: with :meth:`uses_history`, (T, L, V, 3, H, W) the body images ``self.history[l]`` frames
                before each training frame (its clip's first frame where there are fewer).
            target: (T, V, 3, H, W) their garment images, encoded.
            mask: (V, 1, H, W) the garment template's silhouette (the body's is where any body image is
                not zero: body images are rendered through one fixed raster).
            template: (V, 3, H, W) the rest garment's image; needed with ``anchor``.
            loose: whether the garment hangs free of the body (skirt, dress); with ``gain_loose_only`` only
                such a garment gets the anchor gain.
            body_weight: (V, 1, H, W) in [0, 1], how much each body pixel counts in the components (None: all
                alike); with ``garment_bones`` the share of its skinning on the bones that carry the garment
                (:meth:`~skinfree.render.image_dataset.RenderCache.garment_bone_weight`), which it then needs.

        Returns:
            ``frames``, ``components`` and ``train_mae`` (mean |ridge - target| over the garment pixels, image units).
        """
        t = body.shape[0]
        if t < 2:
            raise SkinfreeError(f"the ridge base of {garment!r} needs at least 2 training frames, got {t}")
        history = self._check_history(garment, history, body)
        self._check_body_weight(garment, body, body_weight)
        if self.kernel > 0 and t > KERNEL_MAX_FRAMES:
            keep = torch.linspace(0, t - 1, KERNEL_MAX_FRAMES).round().long()
            body, target, t = body[keep], target[keep], KERNEL_MAX_FRAMES
            history = None if history is None else history[keep]
        xi = torch.nonzero(body.reshape(t, -1).abs().amax(0) > 0).squeeze(1)
        yi = torch.nonzero((mask > 0.5).expand_as(target[0]).reshape(-1)).squeeze(1)
        x = body.reshape(t, -1)[:, xi].double()
        y = target.reshape(t, -1)[:, yi].double()
        anchor: dict[str, torch.Tensor] = {}
        if self.anchor:
            if template is None:
                raise SkinfreeError(f"the anchored ridge base of {garment!r} needs the template image")
            anchor, offset = self._fit_anchor(body, target, template, y, yi, loose)
            y = y - offset
        mx, my = x.mean(0), y.mean(0)
        k = max(1, min(self.components, t - 1, x.shape[1]))
        pw = None if body_weight is None else \
            body_weight.expand(-1, body.shape[2], -1, -1).reshape(-1)[xi].double().clamp(0, 1)
        _, _, vt = torch.linalg.svd(x - mx if pw is None else (x - mx) * pw, full_matrices=False)
        # weighting the pixels before the SVD and folding the weight into the basis leaves forward unchanged
        basis = (vt[:k].T if pw is None else vt[:k].T * pw[:, None]).contiguous()
        z = (x - mx) @ basis
        reg = self.lam * float((z * z).sum(0).mean()) + 1e-12
        values = {"x_index": xi, "y_index": yi, "mean_x": mx.float(), "basis": basis.float(), "mean_y": my.float()}
        if self.kernel > 0:
            lagged = [] if history is None else [(history[:, j].reshape(t, -1)[:, xi].double() - mx) @ basis
                                                 for j in range(history.shape[1])]
            w, fitted = self._fit_kernel(z, lagged, y - my, reg, values)
        else:
            w = torch.linalg.solve(z.T @ z + reg * torch.eye(k, dtype=z.dtype), z.T @ (y - my))
            fitted = z @ w
        values["weight"] = w.float()
        values.update(anchor)
        self._store(garment, values)
        train_mae = float((fitted - (y - my)).abs().mean())
        return {"frames": t, "components": k, "train_mae": train_mae}

    def _check_body_weight(self, garment: str, body: torch.Tensor, body_weight: torch.Tensor | None) -> None:
        """Raise unless ``body_weight`` is given where ``garment_bones`` needs it and fits ``body``."""
        if self.garment_bones and body_weight is None:
            raise SkinfreeError(f"the ridge base of {garment!r} reads the garment's bones only "
                                "(model.base_garment_bones) and needs their weight image")
        if body_weight is not None and tuple(body_weight.shape) != (body.shape[1], 1, *body.shape[3:]):
            raise SkinfreeError(f"the body pixel weight of {garment!r} must be {(body.shape[1], 1, *body.shape[3:])}, "
                                f"got {tuple(body_weight.shape)}")

    def _fit_anchor(self, body: torch.Tensor, target: torch.Tensor, template: torch.Tensor, y: torch.Tensor,
                    yi: torch.Tensor, loose: bool) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """The anchor of each garment pixel (buffers ``anchor_mask``, ``anchor_const``, ``anchor_index``, each
        (Dy,)) and (T, Dy) its value on the training frames, from the body images ``body`` (T, V, 3, H, W), the
        garment pixels ``y`` (T, Dy) of ``target`` at ``yi`` and the rest garment's image ``template``."""
        t = body.shape[0]
        v, c, h, w = target.shape[1:]
        cover = body.abs().amax((0, 2)) > 0  # (V, H, W)
        src = nearest_covered(cover) if self.fill else \
            torch.where(cover, torch.arange(v * h * w).view(v, h, w), torch.tensor(-1))
        # channel ch of pixel p follows channel ch of its source pixel
        chan = torch.arange(c).view(1, c, 1, 1)
        s = src.view(v, 1, h, w)
        flat = (s // (h * w)) * c * h * w + chan * h * w + s % (h * w)
        idx = torch.where(s >= 0, flat, torch.tensor(-1)).reshape(-1)[yi]
        covered = (idx >= 0).double()
        idx = idx.clamp(min=0)
        b = body.reshape(t, -1)[:, idx].double()
        tpl = template.reshape(-1)[yi].double()
        gain = covered
        if self.anchor_gain > 0 and (loose or not self.gain_loose_only):
            # each pixel and channel follows its body pixel by its least-squares factor, blended with 1
            bc, yc = b - b.mean(0), y - y.mean(0)
            var = (bc * bc).mean(0)
            moves = var > 1e-10  # a body pixel that never moves gives no factor
            fitted = torch.where(moves, (bc * yc).mean(0) / var.clamp(min=1e-10), torch.ones_like(var))
            gain = covered * (1 + self.anchor_gain * (fitted - 1))
        const = covered * y.mean(0) - gain * b.mean(0) + (1 - covered) * (tpl + (y - tpl).mean(0))
        return {"anchor_mask": gain.float(), "anchor_const": const.float(), "anchor_index": idx}, gain * b + const

    def _fit_kernel(self, z: torch.Tensor, lagged: list[torch.Tensor], yc: torch.Tensor, reg: float,
                    values: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The kernel ridge on components ``z`` (T, k) and their values ``lagged`` (L of (T, k)) the history's
        lags before, fitted to the centred garment pixels ``yc`` (T, Dy) with damping ``reg``: returns the linear
        part's weight (k, Dy) and the fitted (T, Dy); the Gaussian part's buffers go into ``values``."""
        t = z.shape[0]
        zk = kernel_features(z, lagged)
        scale = _median_scale(zk, self.kernel_width)
        c = self.kernel * float((z * z).sum(1).mean())  # relative to the current frame's linear kernel
        rbf = _rbf(zk, zk, scale)
        alpha = torch.linalg.solve(z @ z.T + c * rbf + reg * torch.eye(t, dtype=z.dtype), yc)
        w = z.T @ alpha  # the linear part in the primal
        gauss = c * alpha
        if 0 < self.kernel_rank < min(gauss.shape):
            # keep the Gaussian part's outputs in the span of its main directions on the training frames
            _, _, vt = torch.linalg.svd(rbf @ gauss, full_matrices=False)
            out = vt[: self.kernel_rank]
            gauss = gauss @ out.T
            values["kernel_out"] = out.float()
            fitted = z @ w + rbf @ gauss @ out
        else:
            fitted = z @ w + rbf @ gauss
        values.update(kernel_points=zk.float(), kernel_alpha=gauss.float(), kernel_scale=scale.float())
        if lagged:
            values["kernel_lags"] = torch.tensor(self.history, dtype=torch.long)
        return w, fitted

    def _store(self, garment: str, values: dict[str, torch.Tensor]) -> None:
        """Replace garment ``garment``'s buffers by ``values`` (field -> tensor)."""
        for name in _FIELDS:
            key = self._key(garment, name)
            if hasattr(self, key):
                delattr(self, key)
        for name, v in values.items():
            self.register_buffer(self._key(garment, name), v.to(self.device_of()))

    def _check_history(self, garment: str, history: torch.Tensor | None, body: torch.Tensor,
                       lags: tuple[int, ...] | None = None) -> torch.Tensor | None:
        """``history`` if this base (or a fitted garment's ``lags``) needs it and it fits ``body``; else None."""
        lags = (self.history if self.uses_history() else ()) if lags is None else lags
        if not lags:
            return None
        if history is None:
            raise SkinfreeError(f"the ridge base of {garment!r} needs the body images {', '.join(map(str, lags))} "
                                f"frames before each frame (model.base_history)")
        want = (body.shape[0], len(lags), *body.shape[1:])
        if tuple(history.shape) != want:
            raise SkinfreeError(f"earlier body images for the ridge base of {garment!r} must be {want}, "
                                f"got {tuple(history.shape)}")
        return history

    def lags(self, garment: str) -> tuple[int, ...]:
        """The lags, in frames, of the earlier body images garment ``garment``'s fitted base takes (may be ())."""
        key = self._key(garment, "kernel_lags")
        return tuple(int(v) for v in getattr(self, key).tolist()) if hasattr(self, key) else ()

    def device_of(self) -> torch.device:
        b = next(iter(self.buffers()), None)
        return b.device if b is not None else torch.device("cpu")

    def forward(self, names: Iterable[str], body: torch.Tensor, history: torch.Tensor | None = None) -> torch.Tensor:
        """(B, V, 3, H, W) base images for body images ``body`` (B, V, 3, H, W) of garments ``names`` (B);
        zero outside each garment's silhouette. ``history`` (B, L, V, 3, H, W): the body images :meth:`lags`
        frames before each frame, for garments fitted with them (ignored by the others)."""
        names = list(names)
        if len(names) != body.shape[0]:
            raise SkinfreeError(f"{len(names)} garment names for {body.shape[0]} frames")
        out = torch.zeros_like(body)
        flat_in = body.reshape(body.shape[0], -1)
        flat_out = out.view(body.shape[0], -1)
        for g in dict.fromkeys(names):
            if not self.has(g):
                raise SkinfreeError(f"the network's ridge base was not fitted for garment {g!r} "
                                    f"(fitted: {', '.join(self.garments) or 'none'})")
            idx = torch.tensor([i for i, n in enumerate(names) if n == g], device=body.device)
            p = {f: getattr(self, self._key(g, f)) for f in _FIELDS if hasattr(self, self._key(g, f))}
            rows = flat_out[idx]
            rows[:, p["y_index"]] = self._predict(g, p, flat_in[idx], body, history, idx).to(out.dtype)
            flat_out[idx] = rows
        return out

    def _predict(self, g: str, p: dict[str, torch.Tensor], rows_in: torch.Tensor, body: torch.Tensor,
                 history: torch.Tensor | None, idx: torch.Tensor) -> torch.Tensor:
        """(b, Dy) garment ``g``'s base at its garment pixels for the flat body images ``rows_in`` (b, V*3*H*W),
        frames ``idx`` of the batch ``body`` / ``history``; ``p`` its buffers by field."""
        x = rows_in[:, p["x_index"]].to(p["basis"].dtype)
        z = (x - p["mean_x"]) @ p["basis"]
        y = z @ p["weight"] + p["mean_y"]
        if "kernel_alpha" in p:
            lagged = []
            if self.lags(g):
                lags = self.lags(g)
                h = self._check_history(g, history, body, lags)[idx]
                lagged = [(h[:, j].reshape(len(idx), -1)[:, p["x_index"]].to(z.dtype) - p["mean_x"]) @ p["basis"]
                          for j in range(len(lags))]
            km = _rbf(kernel_features(z, lagged), p["kernel_points"], p["kernel_scale"])
            g_out = km @ p["kernel_alpha"]
            y = y + (g_out @ p["kernel_out"] if "kernel_out" in p else g_out)
        if "anchor_mask" in p:
            src = p.get("anchor_index", p["y_index"])
            y = y + p["anchor_mask"] * rows_in[:, src].to(y.dtype) + p["anchor_const"]
        return y
