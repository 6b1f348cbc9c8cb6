"""Shared machinery of the baselines that reuse the image-transfer networks (IT + LBS, LBS + IT, Auto-UV).

Each variant changes what the networks see or predict, never the networks, the trainer or the fusion:
it provides frame-image dicts in the trainer's contract (:mod:`skinfree.train.data`: ``template_<m>``,
``body_<m>``, ``target_<m>`` (V, 3, H, W) in [0, 1], ``mask``, ``template``) and turns the networks'
images back into vertices. Training runs :func:`skinfree.train.train` with the same :class:`TrainConfig`
as our method (``train_config`` / ``train_overrides``), so comparisons use one schedule.

Folder: ``OUT/baseline.json``, ``OUT/model.safetensors`` (template, skinning weights...), ``OUT/run/``
(the trainer's run folder: ``pos/``, ``nrm/``, ``config.json``). Prediction re-reads the rasters of the
dataset the baseline was trained on (its folder must still exist), with the position encoding recorded at
training time.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from skinfree.baselines.common import (
    TorchBaseline,
    check_motion,
    prepare_clips,
    template_buffers,
    template_from_buffers,
    template_meta,
)
from skinfree.baselines.store import config_digest, is_trained, resolve_config, save_baseline
from skinfree.body import get_body
from skinfree.body.base import BodyOutput
from skinfree.config import config_to_dict
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.fusion.fuse import DEFAULT_PRESET, Fuser, FusionConfig
from skinfree.geometry.mesh import vertex_normals
from skinfree.io import atomic_write_text
from skinfree.model.linear_base import earlier_frames
from skinfree.model.network import predict_views
from skinfree.render.encoding import PositionEncoding, decode_normals, encode_normals
from skinfree.render.image_dataset import ClipFrames, RenderCache
from skinfree.train.checkpoint import has_checkpoint, load_run
from skinfree.train.config import identity_dict, make_train_config
from skinfree.train.data import history_key
from skinfree.train.run import train_frames
from skinfree.train.trainer import prepare_run

RUN = "run"
_RUN_DIGEST = ".baseline_digest"
#: Settings that only change how a trained baseline predicts: changing them keeps the networks.
PREDICT_ONLY = ("fusion_preset", "init_steps", "fusion_steps", "predict_batch")


@dataclass
class ImageVariantConfig:
    """Settings of the image-transfer baselines.

    Attributes:
        train_config: TrainConfig YAML file or preset name (``cpu``, ``paper``); None: the CPU default.
        train_overrides: ``key=value`` overrides of it (e.g. ``iterations=500``, ``render.image_size=128``).
        fusion_preset: fusion preset (``fast``, ``full``, ``init``, ``init+Le``, ``init+Le+Lr``), as our model's.
        init_steps, fusion_steps: override the preset's Adam steps (None: keep).
        predict_batch: frames per network / fusion batch when predicting.
    """

    train_config: str | None = None
    train_overrides: list[str] = field(default_factory=list)
    fusion_preset: str = DEFAULT_PRESET
    init_steps: int | None = None
    fusion_steps: int | None = None
    predict_batch: int = 16

    def validate(self) -> None:
        if self.predict_batch < 1:
            raise SkinfreeError("predict_batch must be >= 1")

    def fusion_config(self):
        extra = {k: getattr(self, k) for k in ("init_steps", "fusion_steps") if getattr(self, k) is not None}
        return FusionConfig.preset(self.fusion_preset, **extra)

    def train_cfg(self, base: str = "template", anchor: bool = True):
        """The networks' TrainConfig: ``base`` ``"template"`` (the paper's variants: the residual is added to
        the template image, the paper's decoder) or ``"ridge"`` (our networks and base; ``anchor`` False where
        the targets do not follow the posed body, as IT + LBS's canonical ones)."""
        if base == "template":
            forced = ["model.base=template", "model.base_anchor=false", "model.base_kernel=0",
                      "model.decoder.skip_channels=0", "model.residual_scale=1.0"]
        else:
            forced = [] if anchor else ["model.base_anchor=false"]
        cfg = make_train_config(self.train_config, [*forced, *self.train_overrides])
        if cfg.model.base != base:
            raise SkinfreeError(f"this baseline takes model.base={base} only, got {cfg.model.base!r}")
        return cfg


def rgb(positions: torch.Tensor, normals: torch.Tensor, enc: PositionEncoding) -> torch.Tensor:
    """(…, N, 6) RGB attributes: encoded positions then encoded normals."""
    return torch.cat([enc.encode(positions), encode_normals(normals)], -1)


def render_pair(renderer, positions: torch.Tensor, normals: torch.Tensor | None, faces, enc: PositionEncoding
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Position and normal images (B, V, 3, H, W) of vertices (B, N, 3) through a fixed raster."""
    if normals is None:
        normals = vertex_normals(positions, faces)
    with torch.no_grad():
        img = renderer(rgb(positions, normals, enc))
    return img[:, :, :3].contiguous(), img[:, :, 3:].contiguous()


class FrameItems(ClipFrames):
    """One frame-image dict per (clip, frame), made by a baseline's ``_item``; with ``lags`` each item also
    holds the earlier frames' body images, and the dataset answers what a ridge base asks of it (its garment,
    the garment's bones), as :class:`~skinfree.render.image_dataset.FrameImageDataset` does."""

    def __init__(self, owner: "ImageBaseline", clip_ids: list[str], lags: tuple[int, ...] = ()) -> None:
        self.owner, self.lags = owner, tuple(lags)
        self.cache = owner.cache
        self.index = [(c, k) for c in clip_ids for k in range(owner._num_frames(c))]

    @property
    def templates(self) -> list[str]:
        return [self.owner.template.name]

    def garment_bone_weight(self, template: str) -> torch.Tensor:
        """(V, 1, H, W) the garment's bone weight on the body raster of the first clip's shape."""
        shape = self.owner._clips[self.index[0][0]].body_shape
        return self.cache.garment_bone_weight(template, np.asarray(shape, np.float32))

    def frame(self, clip_id: str, k: int) -> dict:
        item = self.owner._item(clip_id, k)
        if self.lags:
            item[history_key("pos")] = self.cache.body_pos_history(clip_id, k, self.lags)
        return item


class ImageBaseline(TorchBaseline):
    """Base of the image-transfer variants: training through the shared trainer, fused prediction."""

    config_class = ImageVariantConfig
    #: what the networks' residual is added to (see :meth:`ImageVariantConfig.train_cfg`)
    base = "template"
    anchor = True

    # -- hooks ----------------------------------------------------------------------------------
    def _prepare(self, dataset: GarmentDataset, template: str) -> None:
        """Everything the items and predictions need that depends only on the template (fit and load)."""

    def _item(self, cid: str, k: int) -> dict:
        raise NotImplementedError

    def _predict_frames(self, bo, shape: np.ndarray, history: torch.Tensor | None = None) -> np.ndarray:
        """(B, N, 3) world-frame vertices for a posed-body batch ``bo`` (``history`` (B, L, V, 3, H, W): the body
        position images :meth:`lags` frames before each, for a ridge base that looks back)."""
        raise NotImplementedError

    def _extra_buffers(self) -> dict[str, torch.Tensor]:
        return {}

    # -- shared ---------------------------------------------------------------------------------
    def _num_frames(self, cid: str) -> int:
        return self.cache.clip_attributes(cid).num_frames

    def _open_cache(self, dataset_dir, image_size: int, fov: float, margin: float, enc: dict | None):
        self.cache = RenderCache(dataset_dir, image_size, fov, margin,
                                 encoding=None if enc is None else PositionEncoding.from_dict(enc))
        self.enc = self.cache.encoding()

    def fit(self, dataset: GarmentDataset, template: str, config: ImageVariantConfig | dict | None = None,
            out_dir: str | Path = "baseline_it", progress: bool = True) -> None:
        """Train f_p and f_n of this variant on the train split of ``template``; save to ``out_dir``."""
        cfg = resolve_config(ImageVariantConfig, config)
        tcfg = cfg.train_cfg(self.base, self.anchor)
        out_dir = Path(out_dir)
        clips = prepare_clips(dataset, template, "train")
        val_ids = dataset.clip_ids(split=tcfg.data.val_split, template=template) if tcfg.data.val_split else []
        trained_by = {k: v for k, v in config_to_dict(cfg).items() if k not in PREDICT_ONLY}
        digest = config_digest({"name": self.name, "config": trained_by, "train": identity_dict(tcfg),
                                "template": template, "clips": [c.clip_id for c in clips], "val": val_ids,
                                "plan": dataset.manifest.get("plan_digest"), "root": str(dataset.root.resolve())})
        if is_trained(out_dir, self.name, digest):
            self.__dict__.update(type(self).load(out_dir).__dict__)
            if config_to_dict(self.config) != config_to_dict(cfg):  # new prediction settings, same networks
                self.config, self._fuser = cfg, None
                save_baseline(out_dir, self.name, cfg, self.meta, None, self.buffers)
            return
        # The completion marker goes first: a retrain interrupted later must not leave an old baseline.json
        # vouching for networks that are half-overwritten.
        (out_dir / "baseline.json").unlink(missing_ok=True)
        self.config = cfg
        self.body, self.template = dataset.body(), dataset.template(template)
        self._open_cache(dataset, tcfg.render.image_size, tcfg.render.fov_deg, tcfg.render.margin, None)
        self._prepare(dataset, template)
        self._clips = {c.clip_id: c for c in clips}
        lags = tuple(tcfg.model.history_lags())
        train_ds = FrameItems(self, [c.clip_id for c in clips], lags)
        val_ds = None
        if val_ids:
            self._clips.update({c.clip_id: c for c in prepare_clips(dataset, template, tcfg.data.val_split)})
            val_ds = FrameItems(self, val_ids, lags)
        run = out_dir / RUN
        stamp = run / _RUN_DIGEST
        resume = stamp.exists() and stamp.read_text().strip() == digest and has_checkpoint(run / "pos")
        if run.exists() and not resume:
            shutil.rmtree(run)  # our own folder, from another config or a run that never checkpointed
        run.mkdir(parents=True, exist_ok=True)
        atomic_write_text(stamp, digest)
        train_frames(prepare_run(run, tcfg, resume), train_ds, val_ds, run, "both", resume=resume, quiet=not progress)
        self.meta = {**template_meta(self.template), "body": self.body.name, "digest": digest,
                     "dataset": str(dataset.root.resolve()), "image_size": tcfg.render.image_size,
                     "fov_deg": self.cache.fov_deg, "margin": self.cache.margin, "encoding": self.enc.to_dict(),
                     "train_clips": [c.clip_id for c in clips]}
        self.buffers = {**template_buffers(self.template), **self._extra_buffers()}
        self._clips = {}
        self._load_nets(run)
        save_baseline(out_dir, self.name, self.config, self.meta, None, self.buffers)

    def _load_nets(self, run: Path) -> None:
        self.nets, _ = load_run(run, "cpu", ("pos", "nrm"))
        self.run_dir = run

    def save(self, directory: str | os.PathLike) -> None:
        """Write to ``directory`` (the run folder is copied along when it lives elsewhere)."""
        self._require_trained()
        d = Path(directory)
        if (d / RUN).resolve() != Path(self.run_dir).resolve():
            shutil.copytree(self.run_dir, d / RUN, dirs_exist_ok=True)
        save_baseline(d, self.name, self.config, self.meta, None, self.buffers)

    @classmethod
    def load(cls, directory: str | os.PathLike):
        """Read a baseline saved by :meth:`save`."""
        obj, _ = cls._read_saved(directory)
        obj.body = get_body(obj.meta["body"])
        obj.template = template_from_buffers(obj.buffers, obj.meta)
        ds_dir = Path(obj.meta["dataset"])
        if not (ds_dir / "manifest.json").exists():
            raise SkinfreeError(f"baseline {directory} needs the dataset it was trained on at {ds_dir} (its rasters)")
        obj._open_cache(ds_dir, obj.meta["image_size"], obj.meta["fov_deg"], obj.meta["margin"], obj.meta["encoding"])
        obj._prepare(obj.cache.dataset, obj.template.name)
        obj._load_nets(Path(directory) / RUN)
        return obj

    @property
    def fuser(self):
        if getattr(self, "_fuser", None) is None:
            self._fuser = Fuser(self.fuse_template(), self.template.faces, self.raster(), self.template.garment_type,
                                self.config.fusion_config())
        return self._fuser

    def fuse_template(self) -> np.ndarray:
        """(N, 3) the template in the frame of the images (normalised body frame)."""
        return self.cache.template_vertices(self.template.name)

    def raster(self):
        return self.cache.garment_raster(self.template.name)

    def lags(self) -> tuple[int, ...]:
        """How many frames back the position network's ridge base looks (none without one)."""
        ridge = self.nets["pos"].ridge
        return () if ridge is None or not ridge.has(self.template.name) else ridge.lags(self.template.name)

    @torch.no_grad()
    def transfer(self, template_images: dict[str, torch.Tensor], body_images: dict[str, torch.Tensor],
                 history: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Decoded network outputs: ``pos`` (B, V, 3, H, W) metres, ``nrm`` unit normals (``history``: see
        :meth:`_predict_frames`)."""
        out = {}
        for m in ("pos", "nrm"):
            t, b = template_images[m], body_images[m]
            if t.ndim == 4:
                t = t.unsqueeze(0).expand(b.shape[0], *t.shape)
            img = predict_views(self.nets[m], t.float(), b.float(), names=[self.template.name] * b.shape[0],
                                history=history if m == "pos" else None)
            if not bool(torch.isfinite(img).all()):
                raise SkinfreeError(f"the {m!r} network of baseline {self.name!r} produced NaN/inf")
            out[m] = img
        return {"pos": self.enc.decode(out["pos"], dim=2), "nrm": decode_normals(out["nrm"], normalize=True, dim=2)}

    def fuse(self, images: dict[str, torch.Tensor], body_bf: torch.Tensor | None) -> torch.Tensor:
        """(B, N, 3) fused vertices in the images' frame (``body_bf`` (B, V, 3) for the collision term)."""
        res = self.fuser(images["pos"], images["nrm"], body_bf, None if body_bf is None else self.body.faces)
        return res.vertices.detach()

    def predict(self, poses, root_translation, body_shape) -> np.ndarray:
        """(T, N, 3) float32 world-frame garment vertices, metres, for a motion (see :class:`Baseline`).

        Not under ``no_grad``: the fusion optimises through the renderer.
        """
        self._require_trained()
        p, tr, s = check_motion(self.body, poses, root_translation, body_shape)
        bo = self.body.forward(p, tr, s)
        out = []
        bsz = self.config.predict_batch
        lags = self.lags()
        # a base that looks back reads earlier frames, across batch boundaries: the motion's body images once
        body_pos = (self.cache.render_body_images(bo.vertices, bo.root_transform, self.template.name, s)["body_pos"]
                    if lags else None)
        for a in range(0, len(p), bsz):
            sl = slice(a, a + bsz)
            sub = BodyOutput(bo.vertices[sl], bo.bone_transforms[sl], bo.root_transform[sl])
            hist = None if body_pos is None else earlier_frames(body_pos, torch.arange(len(p))[sl], lags)
            out.append(np.asarray(self._predict_frames(sub, s, hist), np.float32))
        v = np.concatenate(out)
        if not np.isfinite(v).all():
            raise SkinfreeError(f"baseline {self.name!r} produced non-finite vertices")
        return v
