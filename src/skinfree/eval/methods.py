"""The methods an evaluation compares, and their cached predictions.

Methods are folders: an image-transfer run (``skinfree train``; has ``dataset.json``) or a trained baseline
(has ``baseline.json``). One label given for several folders that cover different garments (the paper trains
one model per garment) makes one method: ``--runs lbs=B/tshirt lbs=B/dress``. Predictions are cached per
method and clip under ``REPORT/predictions`` (atomic), so an interrupted evaluation resumes where it stopped.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from skinfree.baselines.registry import predict_baseline
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.fusion.fuse import DEFAULT_PRESET, FusionConfig
from skinfree.fusion.predict import GarmentPredictor
from skinfree.io import atomic_save_npz
from skinfree.train.run import run_templates

FUSION_ABLATION = ("init", "init+Le", "init+Le+Lr", "full")


@dataclass
class Method:
    """A method to evaluate: ``label`` (report name), ``kind`` (ours | baseline), its folder and, for our
    runs, the fusion settings (``fusion``: a preset or a YAML file, plus ``fusion_overrides``, see
    :meth:`FusionConfig.from_spec`); ``role`` is the baseline's registry name or ``ours``; ``base_only``: our
    run's bases alone, without the networks' residuals (:func:`base_only_method`).

    ``templates`` are the garments it covers (None: every garment of the dataset); ``parts`` maps each
    garment to its own folder when the method is one model per garment (then ``path`` is the first).
    """

    label: str
    kind: str
    path: Path
    role: str
    fusion: str = DEFAULT_PRESET
    templates: list[str] | None = None
    parts: dict[str, Path] = field(default_factory=dict)
    fusion_overrides: list[str] = field(default_factory=list)
    base_only: bool = False

    def fusion_config(self) -> FusionConfig:
        """The fusion settings our run predicts with."""
        return FusionConfig.from_spec(self.fusion, self.fusion_overrides)

    def covers(self, template: str) -> bool:
        return self.templates is None or template in self.templates

    def folder(self, template: str) -> Path:
        """The folder whose model predicts garment ``template``."""
        if not self.covers(template):
            raise SkinfreeError(f"method {self.label!r} has no model for garment {template!r}")
        return self.parts.get(template, self.path)

    @classmethod
    def from_json(cls, d: dict) -> "Method":
        return cls(**{**d, "path": Path(d["path"]), "parts": {t: Path(p) for t, p in d["parts"].items()},
                      "fusion_overrides": list(d.get("fusion_overrides") or []),
                      "base_only": bool(d.get("base_only", False))})

    def to_json(self) -> dict:
        d = {"label": self.label, "kind": self.kind, "path": str(self.path), "role": self.role,
             "fusion": self.fusion, "templates": self.templates, "parts": {t: str(p) for t, p in self.parts.items()}}
        if self.fusion_overrides:  # only then: metrics.json of the default settings stays as it was
            d["fusion_overrides"] = list(self.fusion_overrides)
        if self.base_only:
            d["base_only"] = True
        return d


BASE_ONLY_LABEL = "base only (no network)"


def base_only_method(m: Method) -> Method:
    """Our run ``m`` predicting with its bases alone (the networks' residuals left out), labelled
    :data:`BASE_ONLY_LABEL`: what the learned transfer adds is the difference to ``m``."""
    return replace(m, label=BASE_ONLY_LABEL, role="base_only", base_only=True)


def fusion_ablation_methods(m: Method) -> list[Method]:
    """``m`` with the paper's fusion stages one by one (Table 4, right) and the other fusion mode, each but
    ``m``'s own preset, labelled ``LABEL [preset]``."""
    return [replace(m, label=f"{m.label} [{f}]", role="fusion:" + f, fusion=f)
            for f in (*FUSION_ABLATION, "fast") if f != m.fusion]


def parse_method(spec: str) -> Method:
    """``LABEL=PATH`` or ``PATH`` (label = folder name)."""
    label, _, path = spec.rpartition("=") if "=" in spec else ("", "", spec)
    p = Path(path)
    if (p / "baseline.json").exists():
        info = json.loads((p / "baseline.json").read_text())
        tpl = (info.get("meta") or {}).get("template")
        return Method(label or p.name, "baseline", p, info.get("name", "baseline"), templates=[tpl] if tpl else None)
    if (p / "dataset.json").exists() and (p / "config.json").exists():
        return Method(label or p.name, "ours", p, "ours", templates=run_templates(p))
    raise SkinfreeError(f"{p} is neither a training run (skinfree train) nor a trained baseline")


def merge_methods(methods: list[Method]) -> list[Method]:
    """Join methods that share a label into one method with a folder per garment (order kept)."""
    groups: dict[str, list[Method]] = {}
    for m in methods:
        groups.setdefault(m.label, []).append(m)
    out = []
    for label, ms in groups.items():
        if len(ms) == 1:
            out.append(ms[0])
            continue
        if len({(m.kind, m.role, m.fusion) for m in ms}) != 1:
            raise SkinfreeError(f"the folders labelled {label!r} hold different kinds of method")
        parts: dict[str, Path] = {}
        for m in ms:
            if m.templates is None:
                raise SkinfreeError(f"{m.path} covers every garment, so it cannot share the label {label!r} "
                                    "with other folders")
            for t in m.templates:
                if t in parts:
                    raise SkinfreeError(f"two folders labelled {label!r} both cover garment {t!r}: "
                                        f"{parts[t]} and {m.path}")
                parts[t] = m.path
        out.append(replace(ms[0], templates=sorted(parts), parts=parts))
    return out


class MethodPredictors:
    """Predicts clips with any :class:`Method`; our runs stay loaded per (folder, fusion preset)."""

    def __init__(self, data: Path) -> None:
        self.data = data
        self._ours: dict = {}

    def predict(self, m: Method, clip) -> np.ndarray:
        """(T, N, 3) float32 world-frame vertices (metres) of ``clip`` predicted by ``m``."""
        if m.kind == "baseline":
            return predict_baseline(m.folder(clip.template), clip.motion.poses, clip.motion.root_translation,
                                    clip.body_shape)
        path = m.folder(clip.template)
        key = (str(path), m.fusion, tuple(m.fusion_overrides), m.base_only)
        if key not in self._ours:
            self._ours[key] = GarmentPredictor(path, self.data, m.fusion_config(), base_only=m.base_only)
        gp = self._ours[key]
        return gp.predict(clip.template, clip.motion.poses, clip.motion.root_translation, clip.body_shape).vertices


def safe_label(label: str) -> str:
    """``label`` as a file name: characters other than letters, digits and ``-_.`` become ``_``."""
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in label)


def prediction_path(report: str | os.PathLike, label: str, clip_id: str) -> Path:
    """Where ``evaluate`` caches method ``label``'s prediction of a clip."""
    return Path(report) / "predictions" / safe_label(label) / f"{clip_id}.npz"


def cache_predictions(m: Method, data: str | os.PathLike, report: str | os.PathLike, clip_ids: list[str],
                      predictors: "MethodPredictors | None" = None) -> None:
    """Predict the clips ``clip_ids`` of dataset ``data`` with ``m`` unless cached (atomic, resumable)."""
    ds = GarmentDataset(data)
    preds = predictors or MethodPredictors(Path(data))
    for cid in clip_ids:
        cache = prediction_path(report, m.label, cid)
        if cache.exists():
            continue
        clip = ds.load_clip(cid)
        v = np.asarray(preds.predict(m, clip), np.float32)
        if v.shape != clip.garment_vertices.shape:
            raise SkinfreeError(f"{m.label} predicted {v.shape} for clip {cid}, expected "
                                f"{clip.garment_vertices.shape}")
        atomic_save_npz(cache, vertices=v)


