"""What ``skinfree view`` is pointed at, read into the sequences it shows (all checked before a server starts).

* a sequence file ``.npz`` written by ``skinfree predict`` (:class:`~skinfree.viz.sequence.GarmentSequence`);
* a folder holding such files (``skinfree predict --out``; ``--clip NAME`` picks one of several);
* an evaluation folder (``skinfree evaluate --out``: ``metrics.json`` + ``predictions/``), or a
  ``skinfree demo`` / ``skinfree benchmark`` folder holding one in ``report/``; the ground truth and the body
  come from the evaluation's dataset clip, ``--clip`` picks the clip, ``--method`` the main method and
  ``--compare`` names other methods by label (default: the clip's best other method);
* one cached prediction of an evaluation, ``REPORT/predictions/LABEL/CLIP.npz``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.io import load_npz, read_json
from skinfree.viz.sequence import SEQUENCE_FORMAT, GarmentSequence


def _find_eval_dir(p: Path) -> Path | None:
    """The evaluation folder ``p`` is (or holds as ``report/``, as ``skinfree demo``/``benchmark`` write)."""
    for d in (p, p / "report"):
        if (d / "metrics.json").is_file() and (d / "predictions").is_dir():
            return d
    return None


def _is_prediction_cache(path: Path) -> bool:
    """``REPORT/predictions/LABEL/CLIP.npz``: a prediction cached by ``skinfree evaluate``."""
    return path.suffix == ".npz" and path.parent.parent.name == "predictions" and \
        _find_eval_dir(path.parent.parent.parent) is not None


def _load_sequence_file(path: Path) -> GarmentSequence:
    if not path.exists():
        raise SkinfreeError(f"{path} does not exist")
    if path.suffix != ".npz":
        raise SkinfreeError(f"{path} is not a sequence file (.npz written by skinfree predict)")
    return GarmentSequence.load(path)


def _sequences_in(folder: Path) -> list[Path]:
    out = []
    for f in sorted(folder.glob("*.npz")):
        try:
            z = load_npz(f)
        except SkinfreeError:
            continue
        if "format" in z and str(z["format"]) == SEQUENCE_FORMAT:
            out.append(f)
    return out


def _pick_in_folder(folder: Path, clip: str | None) -> Path:
    files = _sequences_in(folder)
    if clip is not None:
        hit = [f for f in files if f.stem == clip]
        if not hit:
            raise SkinfreeError(f"{folder} has no sequence {clip!r} (has: {', '.join(f.stem for f in files) or 'none'})")
        return hit[0]
    if not files:
        if (folder / "dataset.json").exists() and (folder / "config.json").exists():
            raise SkinfreeError(f"{folder} is a training run: predict a sequence first (skinfree predict --run "
                                f"{folder} --motion CLIP --out DIR) and view DIR")
        if (folder / "manifest.json").exists():
            raise SkinfreeError(f"{folder} is a dataset: view a prediction of one of its clips (skinfree predict) "
                                "or an evaluation on it (skinfree evaluate --out DIR)")
        raise SkinfreeError(f"{folder} holds no sequence file (skinfree predict) and no evaluation (skinfree evaluate)")
    if len(files) > 1:
        raise SkinfreeError(f"{folder} holds {len(files)} sequences: pick one with --clip "
                            f"({', '.join(f.stem for f in files)})")
    return files[0]


def clip_sequence(data: Path, cid: str) -> GarmentSequence:
    """The simulated clip ``cid`` of dataset ``data`` (ground truth + posed body) as a sequence."""
    ds = GarmentDataset(data)
    if cid not in ds.planned_clips:
        raise SkinfreeError(f"dataset {data} has no clip {cid!r}: is it the evaluated dataset?")
    return GarmentSequence.from_clip(ds, cid)


class _Evaluation:
    """An evaluation folder: its methods, clips, cached predictions and the dataset they were made on."""

    def __init__(self, root: Path, data: Path | None) -> None:
        self.root = root
        try:
            self.results = read_json(root / "metrics.json")
            self.labels = [m["label"] for m in self.results["methods"]]
            self.clips = list(self.results["clips"])
        except (KeyError, TypeError, ValueError) as e:
            raise SkinfreeError(f"{root / 'metrics.json'} is not a skinfree evaluation ({e})") from None
        self.methods = {m["label"]: m for m in self.results["methods"]}
        self.data = self._dataset(data)

    def _dataset(self, data: Path | None) -> Path:
        tries = [data] if data is not None else []
        if data is None:
            if self.results.get("dataset"):
                tries.append(Path(self.results["dataset"]))
            tries.append(self.root.parent / "data")  # skinfree demo / benchmark layout
            for m in self.methods.values():
                if m.get("kind") == "ours" and (Path(m["path"]) / "dataset.json").exists():
                    tries.append(Path(read_json(Path(m["path"]) / "dataset.json")["dataset"]))
        for d in tries:
            if (d / "manifest.json").exists():
                return d
        if data is not None:
            raise SkinfreeError(f"--data {data} is not a skinfree dataset (no manifest.json)")
        raise SkinfreeError(f"cannot find the dataset evaluated in {self.root}: name it with --data DATASET")

    def label_of(self, name: str) -> str | None:
        # eval.methods pulls in fusion and the networks; `skinfree --help` imports this module for its defaults
        from skinfree.eval.methods import safe_label

        for lab in self.labels:
            if name in (lab, safe_label(lab)):
                return lab
        return None

    def clip_id(self, clip: str | None) -> str:
        if clip is None:
            if not self.clips:
                raise SkinfreeError(f"{self.root} evaluated no clip")
            return self.clips[0]
        if clip not in self.clips:
            raise SkinfreeError(f"{self.root} has no clip {clip!r} (has: {', '.join(self.clips)})")
        return clip

    def sequences(self, cid: str, labels: list[str]) -> list[GarmentSequence]:
        from skinfree.eval.methods import prediction_path  # see label_of

        clip = clip_sequence(self.data, cid)
        out = []
        for lab in labels:
            p = prediction_path(self.root, lab, cid)
            v = load_npz(p).get("vertices")
            if v is None or v.shape != clip.vertices.shape:
                raise SkinfreeError(f"{p} holds {None if v is None else v.shape}, but clip {cid} of {self.data} "
                                    f"is {clip.vertices.shape}: is --data the evaluated dataset?")
            out.append(GarmentSequence(v, clip.faces, clip.fps, clip.vertices, clip.body_vertices, clip.body_faces,
                                       name=lab))
        return out

    def default_method(self) -> str:
        ours = [lab for lab in self.labels if self.methods[lab].get("role") == "ours"]
        return (ours or self.labels)[0]

    def best_other(self, cid: str, main: str) -> list[str]:
        row = self.results["clips"][cid]
        others = [lab for lab in self.labels if lab != main and isinstance(row.get(lab), dict)]
        return [min(others, key=lambda lab: row[lab]["rmse_mm"])] if others else []


def resolve_inputs(
    target: str | Path,
    compare: Sequence[str] = (),
    *,
    clip: str | None = None,
    method: str | None = None,
    data: str | Path | None = None,
) -> tuple[GarmentSequence, list[GarmentSequence]]:
    """The main sequence and the compare sequences for what a user pointed at (see the module docstring).

    Raises a one-line :class:`SkinfreeError` for a missing file, a file of the wrong format, an unknown clip
    or method, or a folder that holds nothing to show.
    """
    p = Path(target)
    data = Path(data) if data is not None else None
    if not p.exists():
        raise SkinfreeError(f"{p} does not exist")
    ev_dir = _find_eval_dir(p) if p.is_dir() else None
    if p.is_file() and _is_prediction_cache(p):
        ev_dir = _find_eval_dir(p.parent.parent.parent)
        clip = clip or p.stem
        method = method or p.parent.name
    if ev_dir is not None:
        ev = _Evaluation(ev_dir, data)
        cid = ev.clip_id(clip)
        main = ev.default_method() if method is None else ev.label_of(method)
        if main is None:
            raise SkinfreeError(f"{ev_dir} has no method {method!r} (has: {', '.join(ev.labels)})")
        labels, files = [], []
        for c in compare:
            lab = ev.label_of(c)
            if lab is not None:
                labels.append(lab)
            elif Path(c).exists():
                files.append(Path(c))
            else:
                raise SkinfreeError(f"--compare {c!r} is neither a file nor a method of {ev_dir} "
                                    f"(methods: {', '.join(ev.labels)})")
        if not compare:
            labels = ev.best_other(cid, main)
        seqs = ev.sequences(cid, [main, *labels])
        return seqs[0], seqs[1:] + [_compare_file(f, seqs[0], None) for f in files]
    if p.is_dir():
        p = _pick_in_folder(p, clip)
    seq = _load_sequence_file(p)
    return seq, [_compare_file(Path(c), seq, clip) for c in compare]


def _compare_file(p: Path, main: GarmentSequence, clip: str | None) -> GarmentSequence:
    """A ``--compare`` path: a sequence file or folder, or an evaluation's cached prediction (its vertices
    are shown on the main sequence's faces and body)."""
    if not p.exists():
        raise SkinfreeError(f"--compare {p} does not exist")
    if p.is_dir():
        p = _pick_in_folder(p, clip)
    if _is_prediction_cache(p):
        v = load_npz(p).get("vertices")
        if v is None or v.ndim != 3:
            raise SkinfreeError(f"{p} is not a cached prediction (no (T, N, 3) vertices)")
        if v.shape[1] != main.num_vertices or v.shape[0] != main.num_frames:
            raise SkinfreeError(f"cannot compare {p} ({v.shape[0]} frames of {v.shape[1]} vertices) with "
                                f"{main.name!r} ({main.num_frames} frames of {main.num_vertices})")
        return GarmentSequence(v, main.faces, main.fps, body_vertices=main.body_vertices, body_faces=main.body_faces,
                               name=p.parent.name)
    return _load_sequence_file(p)
