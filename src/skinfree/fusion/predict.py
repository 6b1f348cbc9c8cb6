"""Prediction for new motions: pose the body, render its images, transfer with f_p and f_n, fuse, un-normalise.

A trained run folder records which dataset (templates, rasters, position encoding) it was trained on in
``RUN/dataset.json`` (:mod:`skinfree.train.run`); prediction reuses exactly those, so images decode with the
encoding the networks saw.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from skinfree.errors import SkinfreeError
from skinfree.fusion.fuse import DEFAULT_PRESET, Fuser, FusionConfig
from skinfree.geometry.frames import from_body_frame, to_body_frame
from skinfree.io import read_json
from skinfree.model.linear_base import earlier_frames
from skinfree.model.predictor import TransferPredictor
from skinfree.render.encoding import PositionEncoding, decode_normals
from skinfree.render.image_dataset import RenderCache
from skinfree.train.checkpoint import load_run
from skinfree.train.run import RUN_DATA_FILE, run_templates

@dataclass
class Prediction:
    """Predicted garment sequence.

    Attributes:
        vertices: (T, N, 3) float32 world-frame garment vertices, metres.
        body_vertices: (T, V, 3) float32 posed body.
        stages: fusion stage name -> (T, N, 3) world-frame vertices after that stage.
        failed_frames: frame -> reason, for frames whose fusion stopped early (their last finite vertices
            are kept).
        seconds: wall time per part (``body``, ``render``, ``networks``, ``fusion``).
    """

    vertices: np.ndarray
    body_vertices: np.ndarray
    stages: dict[str, np.ndarray] = field(default_factory=dict)
    failed_frames: dict[int, str] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


class GarmentPredictor:
    """Trained networks + the dataset's rasters + fusion, for one run.

    Args:
        run_dir: a folder written by ``skinfree train``.
        dataset_dir: the dataset the run was trained on (default: the one recorded in the run).
        fusion: fusion settings (paper defaults).
        device: where the networks run.
        precision: the networks' precision, ``fp32`` or ``bf16`` (:class:`TransferPredictor`).
        base_only: fuse the networks' bases alone, without their residuals (:class:`TransferPredictor`).
    """

    def __init__(self, run_dir, dataset_dir=None, fusion=None, device: str = "cpu", precision: str = "fp32",
                 base_only: bool = False) -> None:
        run = Path(run_dir)
        meta_path = run / RUN_DATA_FILE
        if not meta_path.exists():
            raise SkinfreeError(f"{run} does not record its dataset ({RUN_DATA_FILE}); was it made by skinfree train?")
        meta = read_json(meta_path)
        self.run = run
        self.net = TransferPredictor(*load_run(run, device), device, precision, base_only)
        missing = {"pos", "nrm"} - set(self.net.modalities)
        if missing:
            raise SkinfreeError(f"{run} has no trained {sorted(missing)[0]!r} network; train both before predicting")
        if self.net.image_size != meta["image_size"]:
            raise SkinfreeError(f"{run}: networks take {self.net.image_size} px images but the run's data was "
                                f"rendered at {meta['image_size']} px")
        self.cache = RenderCache(dataset_dir or meta["dataset"], meta["image_size"], meta["fov_deg"],
                                 meta["margin"], encoding=PositionEncoding.from_dict(meta["encoding"]))
        self.fusion = fusion or FusionConfig.preset(DEFAULT_PRESET)
        self._fusers: dict = {}
        self.templates: list[str] = run_templates(run) or list(meta.get("templates") or self.dataset.template_names)

    @property
    def dataset(self):
        return self.cache.dataset

    def _fuser(self, template: str):
        if template not in self._fusers:
            tpl = self.dataset.template(template)
            self._fusers[template] = Fuser(self.cache.template_vertices(template), tpl.faces,
                                           self.cache.garment_raster(template), tpl.garment_type, self.fusion)
        return self._fusers[template]

    def predict_images(self, template: str, body_vertices: torch.Tensor, root_transform: torch.Tensor,
                       body_shape=None, frames: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Network outputs for posed bodies: ``pos`` (F, V, 3, H, W) metres in the body frame and ``nrm``
        (F, V, 3, H, W) unit normals, for the frames ``frames`` (F,) (None: all) of ``body_vertices`` (T, Nb, 3),
        consecutive frames of one motion: a base that looks back (:meth:`lags`) reads the frames before
        (frame 0 where a lag reaches before it)."""
        if template not in self.templates:
            raise SkinfreeError(f"{self.run} was trained on {', '.join(self.templates)}, not on {template!r}")
        bimg = self.cache.render_body_images(body_vertices, root_transform, template, body_shape)
        timg = self.cache.template_images(template)
        frames = torch.arange(body_vertices.shape[0]) if frames is None else torch.as_tensor(frames).long()
        lags = self.lags(template)
        history = {"pos": earlier_frames(bimg["body_pos"], frames, lags)} if lags else None
        out = self.net.predict(template, {"pos": timg["template_pos"], "nrm": timg["template_nrm"]},
                               {"pos": bimg["body_pos"][frames], "nrm": bimg["body_nrm"][frames]}, history)
        for m, img in out.items():
            bad = ~torch.isfinite(img).flatten(1).all(1)
            if bad.any():
                raise SkinfreeError(f"the {m!r} network produced NaN/inf for frame {int(frames[bad.nonzero()[0]])}")
        enc = self.cache.encoding()
        return {"pos": enc.decode(out["pos"], dim=2), "nrm": decode_normals(out["nrm"], normalize=True, dim=2)}

    def lags(self, template: str) -> tuple[int, ...]:
        """How many frames back the position network's base looks for ``template`` (``model.base_history``)."""
        return self.net.lags(template) if "pos" in self.net.modalities else ()

    def predict(self, template: str, poses, root_translation, body_shape=None, *, batch_size: int = 16,
                progress: bool = False) -> Prediction:
        """Predict the garment ``template`` over a motion.

        Args:
            template: a template of the run's dataset.
            poses: (T, J, 3) axis-angle body poses.
            root_translation: (T, 3) metres.
            body_shape: (S,) body shape (None: the template's).
            batch_size: frames per network/fusion batch.
        """
        import time

        from tqdm import tqdm

        if template not in self.dataset.template_names:
            raise SkinfreeError(f"the run's dataset has no garment {template!r} (has: {self.dataset.template_names})")
        tpl = self.dataset.template(template)
        shape = tpl.body_shape if body_shape is None else np.asarray(body_shape, np.float32)
        body = self.dataset.body()
        poses = torch.as_tensor(np.asarray(poses), dtype=torch.float32)
        if poses.ndim != 3 or poses.shape[1] != len(body.bone_names):
            raise SkinfreeError(f"poses must be (T, {len(body.bone_names)}, 3) for this body, got {tuple(poses.shape)}")
        secs = {"body": 0.0, "render+networks": 0.0, "fusion": 0.0}
        t0 = time.perf_counter()
        bo = body.forward(poses, torch.as_tensor(np.asarray(root_translation), dtype=torch.float32), shape)
        secs["body"] = time.perf_counter() - t0
        fuser = self._fuser(template)
        t = poses.shape[0]
        verts = np.zeros((t, tpl.num_vertices, 3), np.float32)
        stages: dict[str, np.ndarray] = {}
        failed: dict[int, str] = {}
        bar = tqdm(total=t, unit="frame", desc=f"predicting {template}", disable=not progress, dynamic_ncols=True)
        body_faces = body.faces
        lags = self.lags(template)
        for s in range(0, t, batch_size):
            sl = slice(s, min(t, s + batch_size))
            root = bo.root_transform[sl]
            t1 = time.perf_counter()
            back = min(s, max(lags, default=0))  # earlier frames the base looks at
            img = self.predict_images(template, bo.vertices[s - back:sl.stop], bo.root_transform[s - back:sl.stop],
                                      shape, torch.arange(back, back + sl.stop - s))
            t2 = time.perf_counter()
            res = fuser(img["pos"], img["nrm"], to_body_frame(bo.vertices[sl], root), body_faces)
            secs["render+networks"] += t2 - t1
            secs["fusion"] += time.perf_counter() - t2
            verts[sl] = from_body_frame(res.vertices.detach(), root).numpy()
            for name, v in res.stages.items():
                stages.setdefault(name, np.zeros_like(verts))[sl] = from_body_frame(v.detach(), root).numpy()
            failed.update({s + int(k): why for k, why in res.failed_frames.items()})
            bar.update(sl.stop - sl.start)
        bar.close()
        if not np.isfinite(verts).all():  # fusion guarantees this; never hand out a broken mesh
            raise SkinfreeError("prediction produced non-finite vertices")
        return Prediction(verts, bo.vertices.numpy(), stages, failed, secs)
