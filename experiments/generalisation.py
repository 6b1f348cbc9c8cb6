"""How far the test motions lie from the training ones, measured with the CPU default's position base.

    .venv/bin/python experiments/generalisation.py --data data/bench --garment dress
        [--probes where curve drop ceiling lags coverage extra] [--draws 6] [--extra-train DATASET]
        [--components K] [--validate] [--threads N]

Every probe fits the base of ``cpu_model_config()`` (anchored kernel ridge with motion history, the one the
position network adds its residual to) in closed form and prints the test split's image error: the 3D distance
between predicted and true garment images, mean over garment pixels and frames, mm, procedural / mocap (``@``
in the clip name) / all. Each probe is a method of :class:`Probe` that returns its figures; ``main`` prints them.

- ``where``: the error of the base fitted on every training clip, by quarter of the garment's height in the
  images (top to bottom): where a loose garment's error sits.
- ``curve``: fitted on random subsets of n training clips (mean of ``--draws``): does more of the same help?
- ``drop``: without the mocap training clips, without the DeepMimic ones (and with each of them alone), without
  the variant clips (``~mirror``, ``~speed0.8``: all of them, and each variant in turn), and without each
  procedural kind in turn.
- ``ceiling``: each test clip predicted from the training clips; from them plus the other test clips; and from
  all of them with itself (every 2nd frame of the added clips): how far the clip is from every other one, and
  how well this base represents it once it has seen it.
- ``lags``: the default history lags (``model.base_history``), other sets of lags and none. With ``--validate``
  each set is also validated on the training clips alone: every 2nd frame, one group of clips held out at a time
  (a procedural kind, the gait seeds by seed modulo 3, the CMU windows, the DeepMimic ones), the mean image error
  over the groups.
- ``coverage``: for each test clip, how far its body images lie from the nearest training frame's (RMS over the
  body pixels, mm; the images the networks and the base see, so a freedom they do not show counts for nothing),
  which training clip holds most of those neighbours, and the image error of predicting each frame by its
  neighbour's garment (a nearest-neighbour regressor); with ``--extra-train``, also with that dataset's
  training clips among the neighbours.
- ``extra`` (with ``--extra-train``): the base fitted with the training clips of another dataset added (built
  on this dataset's templates, e.g. ``data generate --garment G --train-motion travel_00 ...`` after copying
  its ``templates/G.npz`` in), on this test split and on the other dataset's own test clips.

What these probes found is in docs/findings.md ("base").
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from _frames import stack_frames  # noqa: E402

PROBES = ("where", "curve", "drop", "ceiling", "lags", "coverage", "extra")
LAG_SETS = ((), (2, 6, 12), (3, 9, 18), (1, 3, 6, 12), (2, 4, 8, 16))


def variant_of(clip: str) -> str:
    """The variant suffixes of a training clip id (``~mirror``, ``~speed0.8``, ``~mirror~speed0.8``), "" for none."""
    from skinfree.motion.variants import split_variant, variant_suffix

    return variant_suffix(*split_variant(clip.split("__")[-1].split("@")[0])[1:])


def clip_group(clip: str) -> str:
    """The validation group of a training clip id: ``deepmimic`` or ``cmu`` for a mocap window (by its source), the
    gait seeds by seed modulo 3, else the procedural kind."""
    name = clip.split("__")[-1]
    if "@" in name:
        return "deepmimic" if name.startswith("humanoid3d_") else "cmu"
    kind, _, seed = name.partition("_")
    return f"gait{int(seed.split('_')[0]) % 3}" if kind == "gait" and seed[:1].isdigit() else kind


def image_error(pred: torch.Tensor, target: torch.Tensor, pix: torch.Tensor, mm: float) -> torch.Tensor:
    """(F,) mean 3D distance mm over the garment pixels ``pix`` (V, H, W) of (F, V, 3, H, W) images."""
    return (pred - target).norm(dim=2)[:, pix].mean(1).double() * mm


def shown_bones(data: str, garment: str) -> list[tuple[str, float]]:
    """(bone, share): of the body vertices each bone moves most, the share the garment's body images carry (the
    rest body inside the garment's frame), for bones the images show only in part; left and right, and the
    numbered bones of one kind (``toe1-1``, ``toe2-3``: ``toe``), pooled."""
    import re

    from skinfree.render.image_dataset import RenderCache

    cache = RenderCache(data, image_size=64)
    shape = next(iter(cache.dataset.manifest["body_shapes"].values()))
    ids = cache.body_subset(garment, np.asarray(shape, np.float32))
    body = cache.body
    main = body.skinning_weights.argmax(1).numpy()
    bones = len(body.bone_names)
    total, shown = np.bincount(main, minlength=bones), np.bincount(main[ids], minlength=bones)
    out: dict[str, np.ndarray] = {}
    for b, name in enumerate(body.bone_names):
        key = re.sub(r"[\d-]+$", "", name.removesuffix(".L").removesuffix(".R"))
        out[key] = out.get(key, 0) + np.array([shown[b], total[b]])
    return [(k, s / n) for k, (s, n) in out.items() if s < n]


class Probe:
    """One garment of a dataset at 64², its training and test frames stacked, and the CPU default's position base
    fitted on every training frame (``full``: its per-frame test image error, mm).

    Raises:
        SkinfreeError: the dataset holds no training or test frame of the garment.
    """

    def __init__(self, data: str, garment: str, components: int | None = None):
        from skinfree.model.config import cpu_model_config

        self.data, self.g = str(data), garment
        self.cfg = cpu_model_config()
        if components:
            self.cfg.base_components = components
        self.lags = tuple(self.cfg.history_lags())
        self.tr = stack_frames(self.data, "train", garment, 64, history=self.lags)
        self.te = stack_frames(self.data, "test", garment, 64, history=self.lags)
        self.mask, self.mm = self.tr["mask"].float(), self.tr["mm"]
        self.pix = self.mask[:, 0] > 0.5
        self.clips = np.array(sorted(set(self.tr["clip"])))
        self.mocap = self.te["mocap"]
        self.train = self.take(self.tr, np.ones(len(self.tr["clip"]), bool))
        self.test = self.take(self.te, np.ones(len(self.te["clip"]), bool))
        self.base = self.predict(self.train, self.test)  # (F, V, 3, H, W) the default base on every training clip
        self.per_pixel = (self.base - self.test["target_pos"]).norm(dim=2)[:, self.pix].double() * self.mm
        self.full = self.per_pixel.mean(1)

    def take(self, d: dict, sel: np.ndarray) -> dict:
        """The frames ``sel`` of a stack, as float images (and their history when the base looks back)."""
        idx = torch.from_numpy(np.nonzero(sel)[0])
        keys = ("body_pos", "target_pos") + (("body_pos_history",) if "body_pos_history" in d else ())
        return {k: d[k][idx].float() for k in keys}

    @staticmethod
    def join(*parts: dict) -> dict:
        return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}

    def predict(self, fit: dict, held: dict, base_cfg=None) -> torch.Tensor:
        """(F, V, 3, H, W) the held frames' images under the base (``base_cfg``, default the CPU config's) fitted
        on the fit frames."""
        from skinfree.model.linear_base import RidgeBase

        r = RidgeBase.from_config(base_cfg or self.cfg).for_modality("pos")
        r.fit(self.g, fit["body_pos"], fit["target_pos"], self.mask, self.tr["template_pos"][0].float(),
              fit.get("body_pos_history"), self.tr["loose"], body_weight=self.tr["body_weight"])
        n, hist = len(held["body_pos"]), held.get("body_pos_history")
        return torch.cat([r([self.g] * len(s), held["body_pos"][s], None if hist is None else hist[s])
                          for s in torch.arange(n).split(64)])

    def error(self, fit: dict, held: dict, base_cfg=None) -> torch.Tensor:
        """(F,) image error mm of the held frames under the base fitted on the fit frames."""
        return image_error(self.predict(fit, held, base_cfg), held["target_pos"], self.pix, self.mm)

    def summary(self, e: torch.Tensor, mocap: torch.Tensor | None = None) -> dict:
        """{"procedural", "mocap", "all"}: mean of the per-frame errors ``e`` over each kind (None where none)."""
        m = self.mocap if mocap is None else mocap
        out = {k: float(e[s].mean()) if bool(s.any()) else None for k, s in (("procedural", ~m), ("mocap", m))}
        return {**out, "all": float(e.mean())}

    def where(self) -> dict:
        """{kind: [(mean mm, share of the error %) per quarter of the garment's image height, top to bottom]}."""
        ys = torch.arange(self.pix.shape[1]).view(1, -1, 1).expand_as(self.pix)[self.pix]  # image row per pixel
        edges = np.linspace(int(ys.min()), int(ys.max()) + 1, 5).astype(int)
        out = {}
        for name, sel in (("procedural", ~self.mocap), ("mocap", self.mocap)):
            if bool(sel.any()):
                e = self.per_pixel[sel]
                quarters = [(ys >= edges[b]) & (ys < edges[b + 1]) for b in range(4)]
                out[name] = [(float(e[:, q].mean()), 100 * float(e[:, q].sum() / e.sum())) for q in quarters]
        return out

    def curve(self, draws: int = 6, seed: int = 0) -> dict:
        """{n clips: summary} of bases fitted on random subsets of the training clips (mean over ``draws``)."""
        rng = np.random.default_rng(seed)
        out = {}
        n_all = len(self.clips)
        for n in sorted({n for n in (n_all * f // 4 for f in (1, 2, 3)) if 2 <= n < n_all}):
            errs = [self.error(self.take(self.tr, np.isin(self.tr["clip"], rng.choice(self.clips, n, replace=False))),
                               self.test) for _ in range(draws)]
            out[n] = self.summary(torch.stack(errs).mean(0))
        out[n_all] = self.summary(self.full)
        return out

    def drop(self) -> dict:
        """{label: summary} of bases fitted without some training clips (see the module docstring)."""
        tr, out = self.tr, {}

        def without(keep: np.ndarray) -> dict:
            return self.summary(self.error(self.take(tr, keep), self.test))

        mc = np.array(["@" in c for c in tr["clip"]])
        if mc.any() and not mc.all():
            out[f"without the {len(set(tr['clip'][mc]))} mocap clips"] = without(~mc)
        dm = np.array([clip_group(c) == "deepmimic" for c in tr["clip"]])
        if dm.any() and not dm.all():
            out[f"without the {len(set(tr['clip'][dm]))} DeepMimic clips"] = without(~dm)
            for c in sorted(c for c in set(tr["clip"][dm]) if not variant_of(c)):
                out[f"with only {c.split('__')[-1]} of them"] = without(~dm | (tr["clip"] == c))
        var = np.array([variant_of(c) for c in tr["clip"]])
        if (var != "").any():
            out[f"without the {len(set(tr['clip'][var != '']))} variant clips"] = without(var == "")
            for v in sorted(set(var) - {""}):
                out[f"without the {v} ones"] = without(var != v)
        for k in sorted({c.split("__")[-1].split("_")[0] for c in tr["clip"][~mc]}):
            keep = np.array([("@" in c) or c.split("__")[-1].split("_")[0] != k for c in tr["clip"]])
            if keep.any():
                out[f"without {k}"] = without(keep)
        return out

    def ceiling(self) -> dict:
        """{test clip: (from training, + the other test clips, + all test clips with itself)}, mean mm."""
        te = self.te
        second = np.arange(len(te["clip"])) % 2 == 0
        out = {}
        for c in sorted(set(te["clip"])):
            held = te["clip"] == c
            fits = [self.train, self.join(self.train, self.take(te, second & ~held)),
                    self.join(self.train, self.take(te, second))]
            out[c] = tuple(float(self.error(f, self.take(te, held)).mean()) for f in fits)
        return out

    def lag_sets(self, validate: bool = False, sets=LAG_SETS) -> dict:
        """{lags: {"test": summary, "validation": mean mm or None, "folds": {group: mm}}}, the default lags first.
        Validation needs two groups of training clips; with fewer it is skipped (None)."""
        default = tuple(self.cfg.history_lags())
        union = sorted({lag for s in sets for lag in s} | set(default))
        trh = stack_frames(self.data, "train", self.g, 64, history=tuple(union))
        teh = stack_frames(self.data, "test", self.g, 64, history=tuple(union))
        groups = np.array([clip_group(c) for c in trh["clip"]])
        every2 = np.arange(len(groups)) % 2 == 0
        validate = validate and len(set(groups)) >= 2

        def frames(d: dict, sel: np.ndarray, cols: list[int]) -> dict:  # the selected frames, lags ``cols`` only
            i = torch.from_numpy(np.nonzero(sel)[0])
            out = {k: d[k][i].float() for k in ("body_pos", "target_pos")}
            if cols:
                out["body_pos_history"] = d["body_pos_history"][i][:, cols].float()
            return out

        out = {}
        for lags in dict.fromkeys((default, *sets)):
            c = copy.deepcopy(self.cfg)
            c.base_history = list(lags)
            cols = [union.index(lag) for lag in lags]
            test = self.error(frames(trh, np.ones(len(groups), bool), cols),
                              frames(teh, np.ones(len(teh["clip"]), bool), cols), c)
            folds = {k: float(self.error(frames(trh, every2 & (groups != k), cols),
                                         frames(trh, every2 & (groups == k), cols), c).mean())
                     for k in sorted(set(groups))} if validate else {}
            out[lags] = {"test": self.summary(test), "validation": float(np.mean(list(folds.values())))
                         if folds else None, "folds": folds}
        return out

    def coverage(self, xtr: dict | None = None) -> dict:
        """{"shown": shown_bones, "body_pixels": n, fit name: {test clip: {"distance_mm", "from", "share_pct",
        "neighbour_mm"}}}: the nearest training frame by body image, and its garment as a prediction."""
        tr, te, mm = self.tr, self.te, self.mm
        body_pix = (tr["body_pos"][0] != tr["body_pos"][1:]).any(2).any(0)  # (V, H, W): pixels the body moves

        def flat(d: dict) -> torch.Tensor:
            return d["body_pos"].permute(0, 2, 1, 3, 4)[:, :, body_pix].flatten(1)  # (F, 3 * P)

        out: dict = {"shown": shown_bones(self.data, self.g), "body_pixels": int(body_pix.sum())}
        fits = [("training", tr)]
        if xtr is not None:
            fits.append(("+ extra", {k: np.concatenate([tr[k], xtr[k]]) if isinstance(tr[k], np.ndarray) else
                                     torch.cat([tr[k], xtr[k]]) for k in ("body_pos", "target_pos", "clip")}))
        for name, fit in fits:
            d = torch.cdist(flat(te), flat(fit))
            best, idx = d.min(1)
            best = best / float(body_pix.sum()) ** 0.5 * mm
            err = (fit["target_pos"][idx] - te["target_pos"]).norm(dim=2)[:, self.pix].mean(1) * mm
            per = {}
            for c in sorted(set(te["clip"])):
                sel = torch.from_numpy(te["clip"] == c)
                src, n = np.unique(fit["clip"][idx[sel].numpy()], return_counts=True)
                per[c] = {"distance_mm": float(best[sel].mean()), "from": src[np.argmax(n)].split("__")[-1],
                          "share_pct": 100 * float(n.max() / n.sum()), "neighbour_mm": float(err[sel].mean())}
            out[name] = per
        return out

    def extra(self, xtr: dict, xte: dict) -> dict:
        """{"test": (before, after), "its test": (before, after)}: the base with another dataset's training clips."""
        more = self.join(self.train, self.take(xtr, np.ones(len(xtr["clip"]), bool)))
        x_test = self.take(xte, np.ones(len(xte["clip"]), bool))
        return {"test": (self.summary(self.full), self.summary(self.error(more, self.test))),
                "its test": (float(self.error(self.train, x_test).mean()), float(self.error(more, x_test).mean()))}


def fmt(s: dict) -> str:
    """``procedural / mocap (all A)`` of a summary."""
    part = ["-" if s[k] is None else f"{s[k]:.2f}" for k in ("procedural", "mocap")]
    return f"{part[0]} / {part[1]} (all {s['all']:.2f})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--garment", required=True)
    ap.add_argument("--probes", nargs="+", choices=PROBES, default=list(PROBES))
    ap.add_argument("--draws", type=int, default=6, help="random clip subsets per size (curve)")
    ap.add_argument("--extra-train", help="a dataset on the same templates whose training clips the extra probe adds")
    ap.add_argument("--components", type=int, help="the base's principal components (default: the CPU config's)")
    ap.add_argument("--validate", action="store_true", help="lags: also validate each set on held-out training clips")
    ap.add_argument("--threads", type=int)
    a = ap.parse_args()
    if "extra" in a.probes and not a.extra_train:
        if a.probes != list(PROBES):
            print("the extra probe needs --extra-train DATASET", file=sys.stderr)
            return 2
        a.probes.remove("extra")
    if a.draws < 1 or (a.components is not None and a.components < 1):
        print("--draws and --components must be at least 1", file=sys.stderr)
        return 2

    from skinfree.errors import SkinfreeError
    from skinfree.threads import set_threads

    set_threads(a.threads)
    try:
        p = Probe(a.data, a.garment, a.components)
        xtr = xte = None
        if a.extra_train and {"coverage", "extra"} & set(a.probes):
            enc = p.tr["encoding"]
            xtr = stack_frames(a.extra_train, "train", p.g, 64, history=p.lags, encoding=enc)
            if "extra" in a.probes:  # coverage needs only the training clips
                xte = stack_frames(a.extra_train, "test", p.g, 64, history=p.lags, encoding=enc)
            if not (torch.equal(xtr["template_pos"][0], p.tr["template_pos"][0])
                    and torch.equal(xtr["mask"], p.tr["mask"])):
                raise SkinfreeError(f"{a.extra_train} holds another {p.g!r} template (copy "
                                    f"{a.data}/templates/{p.g}.npz there before simulating)")
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cfg = p.cfg
    print(f"{p.g}: {len(p.clips)} training clips ({len(p.tr['clip'])} frames), {len(p.te['clip'])} test frames "
          f"({int(p.mocap.sum())} mocap); base: kernel weight {cfg.base_kernel:g}, width {cfg.base_kernel_width:g}, "
          f"{cfg.base_components} components, history {list(p.lags)}; test image error mm procedural / mocap")
    print(f"all {len(p.clips)} training clips: {fmt(p.summary(p.full))}", flush=True)
    if "where" in a.probes:
        print("\nwhere: by quarter of the garment's height in the images, top to bottom: mean mm (share of the error)")
        for kind, quarters in p.where().items():
            print(f"  {kind}: " + ", ".join(f"{m:.1f} ({s:.0f} %)" for m, s in quarters))
    if "curve" in a.probes:
        print("\ncurve: random subsets of the training clips (mean of draws)")
        for n, s in p.curve(a.draws).items():
            print(f"  {n:2d} clips: {fmt(s)}", flush=True)
    if "drop" in a.probes:
        print("\ndrop: without some training clips")
        for label, s in p.drop().items():
            print(f"  {label}: {fmt(s)}", flush=True)
    if "ceiling" in a.probes:
        print("\nceiling: each test clip from training / + the other test clips / + all test clips, itself too")
        for c, e in p.ceiling().items():
            tag = " (mocap)" if "@" in c else ""
            print(f"  {c}{tag}: {e[0]:.2f} / {e[1]:.2f} / {e[2]:.2f}", flush=True)
    if "lags" in a.probes:
        res = p.lag_sets(a.validate)
        print(f"\nlags: the Gaussian part's history lags (default {list(p.lags)} first)")
        if a.validate and all(r["validation"] is None for r in res.values()):
            print("  (validation needs two groups of training clips: skipped)")
        for lags, r in res.items():
            line = f"  {list(lags) or 'none'}: {fmt(r['test'])}"
            if r["validation"] is not None:
                line += f"; validation {r['validation']:.2f} (" + " ".join(f"{x:.2f}" for x in r["folds"].values()) + ")"
            print(line, flush=True)
    if "coverage" in a.probes:
        cov = p.coverage(xtr)
        part = cov["shown"]
        print("\ncoverage: the images show only some of the vertices these bones move most (share shown): "
              + ", ".join(f"{k} {100 * v:.0f} %" for k, v in sorted(part, key=lambda kv: -kv[1]) if v > 0)
              + "; none of " + (", ".join(k for k, v in part if v == 0) or "-"))
        print(f"  nearest training frame by body image ({cov['body_pixels']} body pixels): RMS distance mm, the "
              "clip most neighbours come from, the image error mm of its garment as the prediction")
        for name in [k for k in cov if k not in ("shown", "body_pixels")]:
            print(f"  from the {name} clips:")
            for c, r in cov[name].items():
                print(f"    {c.split('__')[-1]}: {r['distance_mm']:.1f} mm, {r['share_pct']:.0f} % from {r['from']}, "
                      f"neighbour's garment {r['neighbour_mm']:.1f} mm")
    if "extra" in a.probes:
        r = p.extra(xtr, xte)
        print(f"\nextra: + the training clips of {a.extra_train} ({', '.join(sorted(set(xtr['clip'])))})")
        print(f"  test: {fmt(r['test'][0])} -> {fmt(r['test'][1])}")
        print(f"  its test clips: {r['its test'][0]:.2f} -> {r['its test'][1]:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
