"""How far the test motions lie from the training ones, measured with the CPU default's position base.

    .venv/bin/python benchmarks/bench_generalisation.py --data data/bench --garment dress
        [--probes where curve drop ceiling arx root mirror velocity parts blend lags anchors sides coverage extra]
        [--draws 6] [--extra-train DATASET] [--components K] [--validate] [--threads N]

Every probe fits the base of ``cpu_model_config()`` (anchored kernel ridge with motion history, the one the
position network adds its residual to) in closed form and prints the test split's image error: the 3D distance
between predicted and true garment images, mean over garment pixels and frames, mm, procedural / mocap (``@``
in the clip name) / all.

- ``where``: the error of the base fitted on every training clip, by quarter of the garment's height in the
  images (top to bottom): where a loose garment's error sits.
- ``curve``: fitted on random subsets of n training clips (mean of ``--draws``): does more of the same help?
- ``drop``: without the mocap training clips, without the DeepMimic ones (and with each of them alone), without
  the variant clips (``~mirror``, ``~speed0.8``: all of them, and each variant in turn), and without each
  procedural kind in turn.
- ``ceiling``: each test clip predicted from the training clips; from them plus the other test clips; and from
  all of them with itself (every 2nd frame of the added clips; its other frames interpolated): how far the
  clip is from every other one, and how well this base represents it when it has seen it.
- ``arx``: a linear dynamical model (ARX) of the garment's principal components driven by the body's, fitted
  with teacher forcing and rolled out over each test clip from the static ridge's first frame, against that
  static ridge on the same components (anchor as the base's; no kernel): a learned temporal model in its
  simplest form.
- ``root``: the root's motion, which the body-frame images leave out: how the test error follows the root's
  tilt, speed, acceleration and spin frame by frame, and the base given them as extra inputs (gravity in the
  body frame; the root's velocity, acceleration and spin over the history lags, each standardised to the
  components' mean spread) in its linear part, its Gaussian part or both.
- ``mirror``: the training frames also enter mirrored left to right (x = 0 is the body's plane of symmetry:
  each view's images flipped, x negated; the garment's *displacement* from its template is mirrored, since a
  draped template is not symmetric); a pixel whose mirror falls outside the body's or the garment's cover takes
  the nearest one inside. Printed first: how far the first training frame's body and the template are from their
  own mirrors.
- ``velocity``: the body's change since the history lags read linearly, where the Gaussian part fades: in the
  base's linear part (``model.base_history_linear`` 1 and 3), and as a per-pixel term (each garment pixel moves
  with its anchor body pixel's change by a per-pixel ridge, damping 0.1 and 1 times the mean feature variance;
  the base fits what remains).
- ``parts``: one base per part of the garment instead of one for all of it, so that a motion unlike any training
  frame as a whole can still be like one limb by limb: the garment's vertices are grouped by the bone that
  carries most of their (nearest-body-vertex) skinning, groups under ``--part-min`` of the vertices joining the
  nearest larger one; each part's base weighs the body pixels by the share of their skinning on that part's bones
  (as ``model.base_garment_bones`` does for the whole garment), and each garment pixel blends the parts' bases
  by the shares of its own vertices (the template's part labels rendered like any vertex attribute).
- ``blend``: the base with the body pixels weighed by the garment's bones (the default) and the base with every
  body pixel alike, their predictions averaged with a share of 1/4, 1/2 and 3/4 for the second: whether the
  two err apart (the second keeps the forearms, which an arm raise may need).
- ``lags``: other sets of history lags (``model.base_history``) than the default's, and none: whether the
  Gaussian part's view of the past is what limits it. With ``--validate`` each set is also validated on the
  training clips alone: every 2nd frame, one group of clips held out at a time (a procedural kind, the gait seeds
  by seed modulo 3, the CMU windows, the DeepMimic ones), the mean image error over the groups.
- ``anchors``: each garment pixel follows a per-pixel linear map of more than its own body pixel, the body pixel
  at its left-right mirror too (a hem spans both legs; the mirror's nearest covered pixel), in the same channel
  or in all three channels of both; fitted per pixel and channel by least squares shrunk towards the default
  anchor (own pixel, factor 1) with damping 1 times each feature's variance, which for the own pixel alone is
  the default's anchor gain of 0.5 (printed first as a check); the kernel base, unanchored, fits what remains.
- ``sides``: one more Gaussian per body side beside the whole body's (``model.base_side_kernel`` 0.5, 1 and 2,
  32 components per side), so that a frame whose legs each lie near some training frame's, in a combination no
  training frame has, is near training; per clip.
- ``coverage``: for each test clip, how far its body images lie from the nearest training frame's (RMS over the
  body pixels, mm; the images the networks and the base see, so a freedom they do not show counts for nothing),
  which training clip holds most of those neighbours, and the image error of predicting each frame by its
  neighbour's garment (a nearest-neighbour regressor); with ``--extra-train``, also with that dataset's
  training clips among the neighbours.
- ``extra`` (with ``--extra-train``): the base fitted with the training clips of another dataset added (built
  on this dataset's templates, e.g. ``data generate --garment G --train-motion travel_00 ...`` after copying
  its ``templates/G.npz`` in), on this test split and on the other dataset's own test clips.
"""

from __future__ import annotations

import argparse
import copy
import sys

import numpy as np
import torch

from _frames import stack_frames

PROBES = ("where", "curve", "drop", "ceiling", "arx", "root", "mirror", "velocity", "parts", "blend", "lags",
          "anchors", "sides", "coverage", "extra")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--garment", required=True)
    ap.add_argument("--probes", nargs="+", choices=PROBES, default=list(PROBES))
    ap.add_argument("--draws", type=int, default=6, help="random clip subsets per size (curve)")
    ap.add_argument("--extra-train", help="a dataset on the same templates whose training clips the extra probe adds")
    ap.add_argument("--components", type=int, help="the base's principal components (default: the CPU config's)")
    ap.add_argument("--part-min", type=float, default=0.1, help="smallest part, as a share of the vertices (parts)")
    ap.add_argument("--validate", action="store_true", help="lags: also validate each set on held-out training clips")
    ap.add_argument("--threads", type=int)
    a = ap.parse_args()
    if "extra" in a.probes and not a.extra_train:
        if a.probes != list(PROBES):
            print("the extra probe needs --extra-train DATASET", file=sys.stderr)
            return 2
        a.probes.remove("extra")

    from skinfree.errors import SkinfreeError
    from skinfree.model.config import cpu_model_config
    from skinfree.model.linear_base import RidgeBase
    from skinfree.threads import set_threads

    set_threads(a.threads)
    if a.draws < 1 or (a.components is not None and a.components < 1):
        print("--draws and --components must be at least 1", file=sys.stderr)
        return 2
    if not 0 < a.part_min < 1:
        print("--part-min must lie between 0 and 1", file=sys.stderr)
        return 2
    cfg = cpu_model_config()
    if a.components:
        cfg.base_components = a.components
    lags = tuple(cfg.history_lags())
    g = a.garment
    try:
        tr = stack_frames(a.data, "train", g, 64, history=lags)
        te = stack_frames(a.data, "test", g, 64, history=lags)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    mask, mm = tr["mask"].float(), tr["mm"]
    pix = mask[:, 0] > 0.5
    clips = np.array(sorted(set(tr["clip"])))
    mocap = te["mocap"]

    def take(d: dict, sel: np.ndarray) -> dict:
        idx = torch.from_numpy(np.nonzero(sel)[0])
        return {k: d[k][idx].float() for k in ("body_pos", "target_pos") + (("body_pos_history",) if lags else ())}

    def join(*parts: dict) -> dict:
        return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}

    loose = tr["loose"]

    def predict(fit: dict, held: dict, base_cfg=None, body_weight: torch.Tensor | None = None) -> torch.Tensor:
        """(F, V, 3, H, W) the held frames' images under the base (``base_cfg``, default the CPU config's) fitted
        on the fit frames, its body pixels weighed by ``body_weight`` (V, 1, H, W) (default: the garment's bones)."""
        r = RidgeBase.from_config(base_cfg or cfg).for_modality("pos")
        r.fit(g, fit["body_pos"], fit["target_pos"], mask, tr["template_pos"][0].float(), fit.get("body_pos_history"),
              loose, body_weight=tr["body_weight"] if body_weight is None else body_weight,
              side_weight=tr["side_weight"] if r.uses_sides() else None)
        n, hist = len(held["body_pos"]), held.get("body_pos_history")
        return torch.cat([r([g] * len(s), held["body_pos"][s], None if hist is None else hist[s])
                          for s in torch.arange(n).split(64)])

    def pixel_error(fit: dict, held: dict) -> torch.Tensor:
        """(F, P) error mm at the garment pixels of the held frames under the base fitted on the fit frames."""
        return (predict(fit, held) - held["target_pos"]).norm(dim=2)[:, pix].double() * mm  # per pixel

    def error(fit: dict, held: dict) -> torch.Tensor:
        """(F,) image error mm of the held frames."""
        return pixel_error(fit, held).mean(1)

    def row(e: torch.Tensor, sel: torch.Tensor | None = None) -> str:
        m = mocap if sel is None else mocap[sel]
        parts = [f"{float(e[s].mean()):.2f}" if bool(s.any()) else "-" for s in (~m, m)]
        return f"{parts[0]} / {parts[1]} (all {float(e.mean()):.2f})"

    test = take(te, np.ones(len(te["clip"]), bool))
    train = take(tr, np.ones(len(tr["clip"]), bool))
    print(f"{g}: {len(clips)} training clips ({len(tr['clip'])} frames), {len(te['clip'])} test frames "
          f"({int(mocap.sum())} mocap); base: kernel weight {cfg.base_kernel:g}, width {cfg.base_kernel_width:g}, "
          f"{cfg.base_components} components, history {list(lags)}; test image error mm procedural / mocap")
    base = predict(train, test)  # the default base on every training clip, which several probes compare with
    per_pixel = (base - test["target_pos"]).norm(dim=2)[:, pix].double() * mm
    full = per_pixel.mean(1)
    print(f"all {len(clips)} training clips: {row(full)}", flush=True)
    rng = np.random.default_rng(0)

    if "where" in a.probes:
        ys = torch.arange(pix.shape[1]).view(1, -1, 1).expand_as(pix)[pix]  # image row of each garment pixel
        edges = np.linspace(int(ys.min()), int(ys.max()) + 1, 5).astype(int)
        print("\nwhere: by quarter of the garment's height in the images, top to bottom: mean mm (share of the error)")
        for name, sel in (("procedural", ~mocap), ("mocap", mocap)):
            if not bool(sel.any()):
                continue
            e = per_pixel[sel]
            parts = [f"{float(e[:, q].mean()):.1f} ({100 * float(e[:, q].sum() / e.sum()):.0f} %)"
                     for q in ((ys >= edges[b]) & (ys < edges[b + 1]) for b in range(4))]
            print(f"  {name}: " + ", ".join(parts), flush=True)

    if "curve" in a.probes:
        print("\ncurve: random subsets of the training clips (mean of draws)")
        for n in sorted({n for n in (len(clips) * f // 4 for f in (1, 2, 3)) if 2 <= n < len(clips)}):
            errs = [error(take(tr, np.isin(tr["clip"], rng.choice(clips, n, replace=False))), test)
                    for _ in range(a.draws)]
            print(f"  {n:2d} clips: {row(torch.stack(errs).mean(0))}", flush=True)
        print(f"  {len(clips):2d} clips: {row(full)}")

    if "drop" in a.probes:
        print("\ndrop: without some training clips")
        mc = np.array(["@" in c for c in tr["clip"]])
        if mc.any() and not mc.all():
            print(f"  without the {len(set(tr['clip'][mc]))} mocap clips: {row(error(take(tr, ~mc), test))}")
        dm = np.array([clip_group(c) == "deepmimic" for c in tr["clip"]])
        if dm.any() and not dm.all():
            print(f"  without the {len(set(tr['clip'][dm]))} DeepMimic clips: {row(error(take(tr, ~dm), test))}")
            for c in sorted(c for c in set(tr["clip"][dm]) if not variant_of(c)):
                keep = ~dm | (tr["clip"] == c)
                print(f"    with only {c.split('__')[-1]}: {row(error(take(tr, keep), test))}", flush=True)
        var = np.array([variant_of(c) for c in tr["clip"]])
        if (var != "").any():
            print(f"  without the {len(set(tr['clip'][var != '']))} variant clips: "
                  f"{row(error(take(tr, var == ''), test))}")
            for v in sorted(set(var) - {""}):
                print(f"  without the {v} ones: {row(error(take(tr, var != v), test))}", flush=True)
        kinds = sorted({c.split("__")[-1].split("_")[0] for c in tr["clip"][~mc]})
        for k in kinds:
            keep = np.array([("@" in c) or c.split("__")[-1].split("_")[0] != k for c in tr["clip"]])
            if not keep.any():
                continue
            print(f"  without {k}: {row(error(take(tr, keep), test))}", flush=True)

    if "ceiling" in a.probes:
        print("\nceiling: each test clip from training / + the other test clips / + all test clips, itself too")
        second = np.arange(len(te["clip"])) % 2 == 0
        for c in sorted(set(te["clip"])):
            held = te["clip"] == c
            hsel = torch.from_numpy(held)
            fits = [train, join(train, take(te, second & ~held)), join(train, take(te, second))]
            e = [float(error(f, take(te, held)).mean()) for f in fits]
            print(f"  {c}{' (mocap)' if bool(mocap[hsel][0]) else ''}: {e[0]:.2f} / {e[1]:.2f} / {e[2]:.2f}",
                  flush=True)

    if "arx" in a.probes:
        arx(tr, te, mask, mm, pix, mocap, g, row)

    if "root" in a.probes:
        root(a.data, cfg, tr, te, mask, mm, pix, mocap, g, row, full)

    if "mirror" in a.probes:
        mirror(train, test, tr, mm, pix, predict, row, full)

    if "velocity" in a.probes:
        velocity(train, test, cfg, mask, mm, pix, predict, row, full)

    if "blend" in a.probes:
        alike = predict(train, test, body_weight=torch.ones_like(tr["body_weight"]))
        e_alike = image_error(alike, test["target_pos"], pix, mm)
        print(f"\nblend: the garment's bones {row(full)}; every body pixel alike {row(e_alike)}")
        if bool((tr["body_weight"] == 1).all()):
            print("  (every body pixel of this garment lies on its bones: the two are one base)")
        else:
            bones = base
            for share in (0.25, 0.5, 0.75):
                e = image_error((1 - share) * bones + share * alike, test["target_pos"], pix, mm)
                print(f"  {share:g} of the second: {row(e)}", flush=True)
            for c in sorted(set(te["clip"])):
                sel = torch.from_numpy(te["clip"] == c)
                mix = image_error(0.5 * (bones[sel] + alike[sel]), test["target_pos"][sel], pix, mm)
                print(f"    {c.split('__')[-1]}: {float(full[sel].mean()):.2f} / {float(e_alike[sel].mean()):.2f} "
                      f"/ half each {float(mix.mean()):.2f}", flush=True)

    if "parts" in a.probes:
        part_bases(a.data, g, train, test, tr, mm, pix, predict, row, full, a.part_min, base)

    if "lags" in a.probes:
        try:
            lag_sets(a.data, g, cfg, pix, mm, predict, row, full, a.validate)
        except SkinfreeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    if "anchors" in a.probes:
        more_anchors(train, test, tr, cfg, mask, mm, pix, predict, row, full)

    if "sides" in a.probes:
        print("\nsides: one more Gaussian per body side (model.base_side_kernel, 32 components per side)")
        clips_te = sorted(set(te["clip"]))

        def per_clip(e: torch.Tensor) -> str:
            return ", ".join(f"{c.split('__')[-1]} {float(e[torch.from_numpy(te['clip'] == c)].mean()):.2f}"
                             for c in clips_te)

        print(f"  weight 0 (the default): {row(full)}; {per_clip(full)}", flush=True)
        for beta in (0.5, 1.0, 2.0):
            c = copy.deepcopy(cfg)
            c.base_side_kernel, c.base_side_components = beta, 32
            e = image_error(predict(train, test, base_cfg=c), test["target_pos"], pix, mm)
            print(f"  weight {beta:g}: {row(e)}; {per_clip(e)}", flush=True)

    xtr = xte = None
    if a.extra_train and {"coverage", "extra"} & set(a.probes):
        try:
            xtr = stack_frames(a.extra_train, "train", g, 64, history=lags, encoding=tr["encoding"])
            if "extra" in a.probes:  # coverage needs only the training clips
                xte = stack_frames(a.extra_train, "test", g, 64, history=lags, encoding=tr["encoding"])
        except SkinfreeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if not (torch.equal(xtr["template_pos"][0], tr["template_pos"][0]) and torch.equal(xtr["mask"], tr["mask"])):
            print(f"error: {a.extra_train} holds another {g!r} template (copy {a.data}/templates/{g}.npz there "
                  f"before simulating)", file=sys.stderr)
            return 2

    if "coverage" in a.probes:
        coverage(a.data, g, tr, te, mm, pix, mocap, xtr)

    if "extra" in a.probes:
        xclips = sorted(set(xtr["clip"]))
        more = join(train, take(xtr, np.ones(len(xtr["clip"]), bool)))
        x_test = take(xte, np.ones(len(xte["clip"]), bool))
        print(f"\nextra: + the {len(xclips)} training clips of {a.extra_train} ({', '.join(xclips)})")
        print(f"  test: {row(full)} -> {row(error(more, test))}")
        print(f"  its test clips ({', '.join(sorted(set(xte['clip'])))}): {float(error(train, x_test).mean()):.2f} -> "
              f"{float(error(more, x_test).mean()):.2f}", flush=True)
    return 0


def shown_bones(data: str, garment: str) -> list[tuple[str, float]]:
    """(bone, share): of the body vertices each bone moves most, the share the garment's body images carry (the
    rest body inside the garment's frame), for bones the images show only in part; left and right, and the
    numbered bones of one kind (``toe1-1``, ``toe2-3``: ``toe``), pooled."""
    import re

    from skinfree.render.image_dataset import RenderCache

    cache = RenderCache(data, resolution=64)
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


def coverage(data: str, garment: str, tr: dict, te: dict, mm: float, pix: torch.Tensor, mocap: torch.Tensor,
             xtr: dict | None) -> None:
    """Per test clip: the nearest training frame by body image, and its garment as a prediction."""
    part = shown_bones(data, garment)
    print("\ncoverage: the images show only some of the vertices these bones move most (share shown): "
          + ", ".join(f"{k} {100 * v:.0f} %" for k, v in sorted(part, key=lambda kv: -kv[1]) if v > 0)
          + "; none of " + (", ".join(k for k, v in part if v == 0) or "-"))
    body_pix = (tr["body_pos"][0] != tr["body_pos"][1:]).any(2).any(0)  # (V, H, W): pixels the body moves

    def flat(d: dict) -> torch.Tensor:
        return d["body_pos"].permute(0, 2, 1, 3, 4)[:, :, body_pix].flatten(1)  # (F, 3 * P)

    def nearest(fit: dict, held: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """(F,) RMS body-image distance mm to the nearest fit frame, and that frame's index."""
        d = torch.cdist(flat(held), flat(fit))
        best, idx = d.min(1)
        return best / float(body_pix.sum()) ** 0.5 * mm, idx

    def garment_error(fit: dict, held: dict, idx: torch.Tensor) -> torch.Tensor:
        """(F,) image error mm of predicting each held frame by its neighbour's garment image."""
        return (fit["target_pos"][idx] - held["target_pos"]).norm(dim=2)[:, pix].mean(1) * mm

    fits = [("training", tr)]
    if xtr is not None:
        fits.append(("+ extra", {k: np.concatenate([tr[k], xtr[k]]) if isinstance(tr[k], np.ndarray) else
                                 torch.cat([tr[k], xtr[k]]) for k in ("body_pos", "target_pos", "clip")}))
    print(f"  nearest training frame by body image ({int(body_pix.sum())} body pixels): RMS distance mm, "
          "the clip most neighbours come from, the image error mm of its garment as the prediction")
    for name, fit in fits:
        best, idx = nearest(fit, te)
        err = garment_error(fit, te, idx)
        print(f"  from the {name} clips:")
        for c in sorted(set(te["clip"])):
            sel = torch.from_numpy(te["clip"] == c)
            src, n = np.unique(fit["clip"][idx[sel].numpy()], return_counts=True)
            top = src[np.argmax(n)].split("__")[-1]
            tag = " (mocap)" if bool(mocap[sel][0]) else ""
            print(f"    {c.split('__')[-1]}{tag}: {float(best[sel].mean()):.1f} mm, "
                  f"{100 * n.max() / n.sum():.0f} % from {top}, neighbour's garment {float(err[sel].mean()):.1f} mm",
                  flush=True)


def part_labels(weights: np.ndarray, vertices: np.ndarray, min_share: float) -> np.ndarray:
    """(N,) part of each garment vertex, 0..P-1: the bone carrying most of its skinning ``weights`` (N, J); a
    group under ``min_share`` of the vertices joins the group of its vertices' nearest vertex outside it
    (``vertices`` (N, 3)), smallest first."""
    from scipy.spatial import cKDTree

    lab = np.asarray(weights).argmax(1)
    while True:
        ids, n = np.unique(lab, return_counts=True)
        if len(ids) == 1 or n.min() >= min_share * len(lab):
            break
        small = ids[np.argmin(n)]
        inside = lab == small
        near = cKDTree(vertices[~inside]).query(vertices[inside])[1]
        lab[inside] = np.bincount(lab[~inside][near]).argmax()
    return np.unique(lab, return_inverse=True)[1]


def part_bases(data: str, g: str, train: dict, test: dict, tr: dict, mm: float, pix: torch.Tensor, predict, row,
          full: torch.Tensor, min_share: float, base: torch.Tensor) -> None:
    """One base per part of the garment, blended per pixel by the parts' shares."""
    from skinfree.body.skinning import garment_bones, nearest_skinning_weights
    from skinfree.render.image_dataset import RenderCache

    cache = RenderCache(data, resolution=int(pix.shape[-1]))
    body, tpl = cache.body, cache.dataset.template(g)
    clip = next(c for c in sorted(set(tr["clip"])))
    shape = np.asarray(cache.clip_info(clip)["body_shape"], np.float32)
    verts = cache.template_vertices(g)
    w = nearest_skinning_weights(verts, cache.rest_body(tpl.body_shape), body.skinning_weights)
    lab = part_labels(w, verts, min_share)
    k = int(lab.max()) + 1
    with torch.no_grad():
        share = cache.garment_renderer(g)(torch.nn.functional.one_hot(torch.from_numpy(lab), k).float())[0]
    share = share / share.sum(1, keepdim=True).clamp_min(1e-6)  # (V, P, H, W) at the garment's pixels
    parents = getattr(body, "bone_parents", None)
    names = getattr(body, "bone_names", None)
    pred = torch.zeros_like(test["target_pos"])
    one = (base - test["target_pos"]).norm(dim=2)  # (F, V, H, W) the garment's one base
    print(f"\nparts: {k} parts of the garment by the bone carrying most of a vertex's skinning (parts under "
          f"{100 * min_share:.0f} % of the vertices joined to their neighbours)")
    for p in range(k):
        bones = torch.from_numpy(garment_bones(w[lab == p], parents))
        bw = body.skinning_weights[:, bones].sum(1, keepdim=True).float()
        with torch.no_grad():
            weight = cache.body_renderer(g, shape)(bw)[0].clamp(0, 1)
        own = predict(train, test, body_weight=weight.float())
        pred += share[:, p:p + 1] * own
        main = np.bincount(w[lab == p].argmax(1)).argmax()
        label = names[main] if names is not None else str(main)
        sel = (share[:, p] > 0.5) & pix
        e_own = (own - test["target_pos"]).norm(dim=2)[:, sel].mean(1).double() * mm
        e_one = one[:, sel].mean(1).double() * mm
        print(f"  part {p} ({label}, {100 * float(np.mean(lab == p)):.0f} % of the vertices, {len(bones)} bones, "
              f"{int(sel.sum())} pixels): one base {row(e_one)} -> its own {row(e_own)}", flush=True)
    e = image_error(pred, test["target_pos"], pix, mm)
    print(f"  blended: {row(full)} -> {row(e)}", flush=True)


def mirror_sources(valid: torch.Tensor) -> torch.Tensor:
    """(V * H * W,) for a (V, H, W) cover: the flat index of each pixel's left-right mirror in its view, or of the
    nearest pixel whose own mirror is covered where that one is not."""
    from skinfree.model.linear_base import nearest_covered

    v, h, w = valid.shape
    near = nearest_covered(valid & valid.flip(-1)).reshape(-1)
    k, r = near // (h * w), near % (h * w)
    return k * h * w + (r // w) * w + (w - 1 - r % w)


def image_error(pred: torch.Tensor, target: torch.Tensor, pix: torch.Tensor, mm: float) -> torch.Tensor:
    """(F,) mean 3D error mm over the garment pixels ``pix`` of predicted images against target ones (F, V, 3, H, W)."""
    return (pred.double() - target.double()).norm(dim=2)[:, pix].mean(1) * mm


def mirror_images(img: torch.Tensor, src: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(..., V, 3, H, W) images (metres: decoded positions or displacements) mirrored: each pixel takes its
    ``src`` pixel's value with x negated; zero outside ``valid`` (V, H, W)."""
    v, h, w = valid.shape
    flat = img.movedim(-3, -1).reshape(*img.shape[:-4], v * h * w, 3)[..., src, :].clone()
    flat[..., 0] = -flat[..., 0]
    out = flat.reshape(*img.shape[:-4], v, h, w, 3).movedim(-1, -3)
    return out * valid.view(v, 1, h, w).to(out.dtype)


def mirror(train: dict, test: dict, tr: dict, mm: float, pix: torch.Tensor, predict, row, full: torch.Tensor) -> None:
    """The mirror probe (see the module docstring)."""
    enc = tr["encoding"]
    lo = torch.tensor(enc.lo, dtype=torch.float64).view(3, 1, 1)
    sc = torch.tensor(enc.scale, dtype=torch.float64).view(3, 1, 1)
    cover = train["body_pos"].abs().amax((0, 2)) > 0
    bsrc, gsrc = mirror_sources(cover), mirror_sources(pix)
    tpl = tr["template_pos"][0] * sc + lo

    def body(img: torch.Tensor) -> torch.Tensor:  # encoded body images, mirrored
        return ((mirror_images(img.double() * sc + lo, bsrc, cover) - lo) / sc * cover[:, None]).float()

    both = cover & cover.flip(-1)
    b0 = train["body_pos"][0].double() * sc + lo
    asym_b = (mirror_images(b0, bsrc, cover) - b0).norm(dim=1)[both] * 1000
    gboth = pix & pix.flip(-1)
    asym_t = (mirror_images(tpl, gsrc, pix) - tpl).norm(dim=1)[gboth] * 1000
    print(f"\nmirror: the first training frame's body against its mirror {float(asym_b.mean()):.1f} mm (mean over "
          f"{int(both.sum())} pixels whose mirror is covered), the template against its mirror "
          f"{float(asym_t.mean()):.1f} mm (p95 {float(asym_t.quantile(0.95)):.1f})")
    disp = train["target_pos"].double() * sc + lo - tpl
    mirrored = {"body_pos": body(train["body_pos"]),
                "target_pos": (((tpl + mirror_images(disp, gsrc, pix)) - lo) / sc * pix[:, None]).float()}
    if "body_pos_history" in train:
        mirrored["body_pos_history"] = body(train["body_pos_history"])
    both_sets = {k: torch.cat([train[k], mirrored[k]]) for k in train}
    e = image_error(predict(both_sets, test), test["target_pos"], pix, mm)
    print(f"  training frames alone: {row(full)}; with their mirrors too: {row(e)}", flush=True)


def channel_index(pixel: torch.Tensor, chan: torch.Tensor | int, hw: int) -> torch.Tensor:
    """Flat index into V*3*H*W of channel ``chan`` of pixels ``pixel`` (flat into V*H*W, ``hw`` = H*W)."""
    return (pixel // hw) * 3 * hw + chan * hw + pixel % hw


def velocity(train: dict, test: dict, cfg, mask: torch.Tensor, mm: float, pix: torch.Tensor, predict, row,
             full: torch.Tensor) -> None:
    """The velocity probe (see the module docstring)."""
    import copy

    from skinfree.model.linear_base import nearest_covered

    if "body_pos_history" not in train:
        print("\nvelocity: the base has no history lags; nothing to probe")
        return
    print("\nvelocity: the body's change since the lags, read linearly")
    for w in (1.0, 3.0):
        c = copy.deepcopy(cfg)
        c.base_history_linear = w
        e = image_error(predict(train, test, c), test["target_pos"], pix, mm)
        print(f"  in the linear part, weight {w:g}: {row(e)} (without: {row(full)})", flush=True)
    v, _, h, w_ = mask.shape
    src = nearest_covered(train["body_pos"].abs().amax((0, 2)) > 0).reshape(-1)
    gp = torch.nonzero(pix.reshape(-1)).squeeze(1)

    def channels(flat: torch.Tensor) -> torch.Tensor:  # (P,) into V*H*W -> (P, 3) into V*3*H*W
        return torch.stack([channel_index(flat, ch, h * w_) for ch in range(3)], 1)

    si, gi = channels(src[gp]), channels(gp)

    def change(d: dict) -> torch.Tensor:  # (F, P, 3 L) the anchor pixel's change since each lag
        b = d["body_pos"].double().flatten(1)[:, si]
        hist = d["body_pos_history"].double()
        return torch.cat([b - hist[:, j].flatten(1)[:, si] for j in range(hist.shape[1])], 2)

    def term(x: torch.Tensor, coef: torch.Tensor) -> torch.Tensor:  # (F, V, 3, H, W) of centred changes x
        out = torch.zeros(len(x), v * 3 * h * w_, dtype=torch.float64)
        out[:, gi.reshape(-1)] = torch.einsum("fpi,pic->fpc", x, coef).flatten(1)
        return out.view(-1, v, 3, h, w_)

    x = change(train)
    xt = change(test) - x.mean(0)
    y = train["target_pos"].double().flatten(1)[:, gi] - train["body_pos"].double().flatten(1)[:, si]
    xc, yc = x - x.mean(0), y - y.mean(0)
    gram = torch.einsum("fpi,fpj->pij", xc, xc)
    for damp in (0.1, 1.0):
        reg = damp * gram.diagonal(dim1=1, dim2=2).mean(1).clamp(min=1e-12)
        coef = torch.linalg.solve(gram + reg[:, None, None] * torch.eye(x.shape[2], dtype=x.dtype),
                                  torch.einsum("fpi,fpc->pic", xc, yc))
        rest = dict(train, target_pos=(train["target_pos"] - term(xc, coef)).float())
        e = image_error(predict(rest, test).double() + term(xt, coef) * mask, test["target_pos"], pix, mm)
        print(f"  per pixel at the anchor, damping {damp:g}: {row(e)}", flush=True)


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


def lag_sets(data: str, g: str, cfg, pix: torch.Tensor, mm: float, predict, row, full: torch.Tensor,
             validate: bool = False) -> None:
    """The lags probe (see the module docstring)."""
    import copy

    union = sorted({lag for s in LAG_SETS for lag in s} | set(cfg.history_lags()))
    trh = stack_frames(data, "train", g, 64, history=tuple(union))
    teh = stack_frames(data, "test", g, 64, history=tuple(union))
    groups = np.array([clip_group(c) for c in trh["clip"]])
    every2 = np.arange(len(groups)) % 2 == 0
    if validate and len(set(groups)) < 2:
        print(f"\nlags: validation needs two groups of training clips, {g!r} has {', '.join(set(groups))} only")
        validate = False

    def frames(d: dict, sel: np.ndarray, cols: list[int]) -> dict:  # the selected frames, lags ``cols`` only
        i = torch.from_numpy(np.nonzero(sel)[0])
        out = {k: d[k][i].float() for k in ("body_pos", "target_pos")}
        if cols:
            out["body_pos_history"] = d["body_pos_history"][i][:, cols].float()
        return out

    def fit_predict(c, cols: list[int], fit: np.ndarray, held: dict, sel: np.ndarray) -> torch.Tensor:
        h = frames(held, sel, cols)
        return image_error(predict(frames(trh, fit, cols), h, c), h["target_pos"], pix, mm)

    print(f"\nlags: the Gaussian part's history lags (default {cfg.history_lags()}: {row(full)})"
          + (f"; validation over groups {', '.join(sorted(set(groups)))}" if validate else ""))
    for lags in ((tuple(cfg.history_lags()),) if validate else ()) + LAG_SETS:
        c = copy.deepcopy(cfg)
        c.base_history = list(lags)
        cols = [union.index(lag) for lag in lags]
        test = fit_predict(c, cols, np.ones(len(groups), bool), teh, np.ones(len(teh["clip"]), bool))
        line = f"  {list(lags) or 'none'}: {row(test)}"
        if validate:
            v = [float(fit_predict(c, cols, every2 & (groups != k), trh, every2 & (groups == k)).mean())
                 for k in sorted(set(groups))]
            line += f"; validation {np.mean(v):.2f} (" + " ".join(f"{x:.2f}" for x in v) + ")"
        print(line, flush=True)


def shrunk_anchor(f: torch.Tensor, y: torch.Tensor, prior: torch.Tensor | int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-output least squares ``y ~ f beta + const``, shrunk towards ``beta = e_prior`` with damping 1 times each
    feature's variance: f (T, D, m) features, y (T, D) targets, prior (D,) or an int, the feature whose prior factor is
    1 (the others 0). Returns beta (D, m) and const (D,). With one feature this is the base's anchor gain of 0.5:
    ``beta = 1 + (g - 1) / 2`` for ``g`` the least-squares factor."""
    fm, ym = f.mean(0), y.mean(0)
    fc, yc = f - fm, y - ym
    gram = torch.einsum("tdi,tdj->dij", fc, fc) / len(f)
    cov = torch.einsum("tdi,td->di", fc, yc) / len(f)
    b0 = torch.zeros(f.shape[1], f.shape[2], dtype=f.dtype)
    b0[torch.arange(f.shape[1]), prior] = 1
    damp = torch.diag_embed(gram.diagonal(dim1=1, dim2=2).clamp(min=1e-10))
    beta = b0 + torch.linalg.solve(gram + damp, (cov - (gram @ b0[..., None])[..., 0])[..., None])[..., 0]
    return beta, ym - (fm * beta).sum(1)


def more_anchors(train: dict, test: dict, tr: dict, cfg, mask: torch.Tensor, mm: float, pix: torch.Tensor,
                 predict, row, full: torch.Tensor) -> None:
    """The anchors probe (see the module docstring)."""
    import copy

    from skinfree.model.linear_base import nearest_covered

    v, _, h, w = mask.shape
    yi = torch.nonzero((mask > 0.5).expand(v, 3, h, w).reshape(-1)).squeeze(1)
    src = nearest_covered(train["body_pos"].abs().amax((0, 2)) > 0)
    vv, ch, yy, xx = (t.reshape(-1)[yi] for t in torch.meshgrid(
        torch.arange(v), torch.arange(3), torch.arange(h), torch.arange(w), indexing="ij"))
    own, mir = src[vv, yy, xx], src[vv, yy, w - 1 - xx]

    def gather(d: dict, idx: torch.Tensor) -> torch.Tensor:  # (F, Dy, m)
        return d["body_pos"].double().flatten(1)[:, idx.reshape(-1)].reshape(len(d["body_pos"]), *idx.shape)

    def image(vals: torch.Tensor) -> torch.Tensor:  # (F, Dy) at the garment pixels -> (F, V, 3, H, W)
        out = torch.zeros(len(vals), v * 3 * h * w, dtype=torch.float64)
        out[:, yi] = vals
        return out.view(-1, v, 3, h, w)

    unanchored = copy.deepcopy(cfg)
    unanchored.base_anchor = False
    y = train["target_pos"].double().flatten(1)[:, yi]
    def col(s: torch.Tensor, chan: torch.Tensor | int) -> torch.Tensor:
        return channel_index(s, chan, h * w)

    layouts = {"own pixel (the default's anchor)": ([col(own, ch)], 0),
               "own and mirrored pixel, same channel": ([col(own, ch), col(mir, ch)], 0),
               "own and mirrored pixel, all three channels": ([col(s, k) for s in (own, mir) for k in range(3)], ch)}
    print(f"\nanchors: more body pixels per garment pixel (the default: {row(full)}; a tight garment's default "
          "follows its own pixel one for one, so the first row differs from it there)")
    for name, (cols, prior) in layouts.items():
        idx = torch.stack(cols, 1)
        f = gather(train, idx)
        beta, const = shrunk_anchor(f, y, prior)
        rest = dict(train, target_pos=(train["target_pos"].double() - image((f * beta).sum(2) + const)).float())
        anchor_test = image((gather(test, idx) * beta).sum(2) + const)
        e = image_error(predict(rest, test, unanchored).double() + anchor_test, test["target_pos"], pix, mm)
        print(f"  {name}: {row(e)}; the anchor alone {row(image_error(anchor_test, test['target_pos'], pix, mm))}",
              flush=True)


def root_motion(data: str, clips, lags: tuple[int, ...]) -> dict:
    """clip -> {feature: (T, 3)}: gravity's direction in the body frame (``grav``), and for each lag l the root's
    velocity ``vel{l}`` (m/s), acceleration ``acc{l}`` (m/s^2) and spin ``spin{l}`` (rad/s) over the last l
    frames, all in the body frame of the current frame (the clip's first frame where there are fewer)."""
    from scipy.spatial.transform import Rotation

    from skinfree.data.dataset import GarmentDataset

    ds = GarmentDataset(data)
    out = {}
    for c in sorted(set(clips)):
        clip = ds.load_clip(c)
        rt = ds.pose_body(clip).root_transform.double()
        r, p, fps = rt[:, :3, :3], rt[:, :3, 3], float(clip.motion.fps)
        t = torch.arange(len(p))
        f = {"grav": torch.einsum("tji,j->ti", r, torch.tensor([0.0, 0.0, -1.0], dtype=r.dtype))}  # z is up
        for lag in lags:
            q, q2 = (t - lag).clamp(min=0), (t - 2 * lag).clamp(min=0)
            f[f"vel{lag}"] = torch.einsum("tji,tj->ti", r, p - p[q]) * fps / lag
            f[f"acc{lag}"] = torch.einsum("tji,tj->ti", r, p - 2 * p[q] + p[q2]) * (fps / lag) ** 2
            turn = Rotation.from_matrix((r.transpose(1, 2) @ r[q]).numpy()).as_rotvec()
            f[f"spin{lag}"] = torch.from_numpy(turn) * fps / lag
        out[c] = f
    return out


def root(data: str, cfg, tr: dict, te: dict, mask: torch.Tensor, mm: float, pix: torch.Tensor, mocap: torch.Tensor,
         g: str, row, full: torch.Tensor) -> None:
    """The root probe (see the module docstring); prints correlations, then one line per input set."""
    from skinfree.model.linear_base import RidgeBase, _rbf, kernel_features

    lags = tuple(cfg.history_lags())
    motion = root_motion(data, list(tr["clip"]) + list(te["clip"]), lags)

    def feats(d: dict, names: list[str]) -> torch.Tensor:
        return torch.stack([torch.cat([motion[c][n][k] for n in names]) for c, k in zip(d["clip"], d["frame"])])

    print("\nroot: the root's motion (the body-frame images leave it out)")
    f_te = feats(te, ["grav", f"vel{lags[0]}", f"acc{lags[0]}", f"spin{lags[0]}"])
    tilt = torch.rad2deg(torch.arccos((-f_te[:, 2]).clamp(-1, 1)))
    for name, d in (("training", tr), ("test", te)):
        ft = feats(d, ["grav", f"vel{lags[0]}"])
        tl = torch.rad2deg(torch.arccos((-ft[:, 2]).clamp(-1, 1)))
        moving = sorted({c for c, x in zip(d["clip"], tl.tolist()) if x > 1e-3})
        print(f"  {name} clips whose root tilts: {len(moving)} of {len(set(d['clip']))}; tilt mean / max over their frames "
              f"{float(tl[tl > 1e-3].mean()) if moving else 0:.1f} / {float(tl.max()):.1f} degrees")
    for c in sorted(set(te["clip"][mocap.numpy()])):
        sel = torch.from_numpy(te["clip"] == c)
        cs = [np.corrcoef(q[sel].numpy(), full[sel].numpy())[0, 1]
              for q in (tilt, f_te[:, 3:6].norm(dim=1), f_te[:, 6:9].norm(dim=1), f_te[:, 9:12].norm(dim=1))]
        print(f"  {c}: tilt mean {float(tilt[sel].mean()):.1f} degrees, speed {float(f_te[sel, 3:6].norm(dim=1).mean()):.2f} "
              f"m/s; correlation of the frame's error with tilt / speed / acceleration / spin "
              + " / ".join(f"{x:+.2f}" for x in cs))

    # the base's own fit (PCA, anchor), then its kernel solve with the root features appended
    r = RidgeBase.from_config(cfg)
    r.fit(g, tr["body_pos"].float(), tr["target_pos"].float(), mask, tr["template_pos"][0].float(),
          tr["body_pos_history"].float(), body_weight=tr["body_weight"])
    p = {f: getattr(r, r._key(g, f)).double() for f in ("mean_x", "basis", "anchor_mask", "anchor_const")}
    xi, yi, ai = (getattr(r, r._key(g, f)) for f in ("x_index", "y_index", "anchor_index"))

    def prep(d: dict):
        n = len(d["body_pos"])
        flat = d["body_pos"].reshape(n, -1)
        z = (flat[:, xi] - p["mean_x"]) @ p["basis"]
        lagged = [(d["body_pos_history"][:, j].reshape(n, -1)[:, xi] - p["mean_x"]) @ p["basis"]
                  for j in range(len(lags))]
        anchor = p["anchor_mask"] * flat[:, ai] + p["anchor_const"]
        return z, kernel_features(z, lagged), anchor, d["target_pos"].reshape(n, -1)[:, yi]

    z, zk, anc, y = prep(tr)
    zt, zkt, anct, yt = prep(te)
    ym = (y - anc).mean(0)
    spread = float(z.std(0).mean())
    reg = cfg.base_lambda * float((z * z).sum(0).mean())
    c = cfg.base_kernel * float((z * z).sum(1).mean())

    def solve(e: torch.Tensor, et: torch.Tensor, w_lin: float, w_kern: float) -> torch.Tensor:
        lin, lint = torch.cat([z, w_lin * e], 1), torch.cat([zt, w_lin * et], 1)
        ker, kert = torch.cat([zk, w_kern * e], 1), torch.cat([zkt, w_kern * et], 1)
        d2 = torch.cdist(ker, ker).square()
        scale = torch.tensor(1.0 / (cfg.base_kernel_width * float(d2[d2 > 0].median())), dtype=z.dtype)
        alpha = torch.linalg.solve(lin @ lin.T + c * _rbf(ker, ker, scale) + reg * torch.eye(len(z), dtype=z.dtype),
                                   y - anc - ym)
        pred = lint @ (lin.T @ alpha) + c * _rbf(kert, ker, scale) @ alpha + ym + anct
        err = torch.zeros(len(yt), te["target_pos"][0].numel(), dtype=z.dtype)
        err[:, yi] = pred - yt
        return err.reshape(te["target_pos"].shape).norm(dim=2)[:, pix].mean(1) * mm

    none, none_t = torch.zeros(len(z), 0, dtype=z.dtype), torch.zeros(len(zt), 0, dtype=z.dtype)
    print(f"  the base's own solve without them: {row(solve(none, none_t, 0, 0))}")
    groups = {"gravity": ["grav"], "acceleration": [f"acc{l}" for l in lags],
              "gravity + acceleration": ["grav"] + [f"acc{l}" for l in lags],
              "all": ["grav"] + [f"{k}{l}" for k in ("vel", "acc", "spin") for l in lags]}
    for name, names in groups.items():
        e, et = feats(tr, names), feats(te, names)
        sd = e.std(0)
        sd[sd < 1e-9] = 1.0
        e, et = e / sd * spread, et / sd * spread
        for w_lin, w_kern, where in ((1, 0, "linear part"), (0, 1, "Gaussian part"), (1, 1, "both")):
            print(f"  + {name} ({where}): {row(solve(e, et, w_lin, w_kern))}", flush=True)


def arx(tr: dict, te: dict, mask: torch.Tensor, mm: float, pix: torch.Tensor, mocap: torch.Tensor, g: str,
        row) -> None:
    """The ARX probe (see the module docstring); prints one line per model."""
    from skinfree.model.linear_base import RidgeBase

    anchor = RidgeBase(1, 1e12, anchor=True)  # damping this large: the anchor alone, plus its mean offset
    anchor.fit(g, tr["body_pos"].float(), tr["target_pos"].float(), mask, tr["template_pos"][0].float())
    b_tr = anchor([g] * len(tr["body_pos"]), tr["body_pos"].float()).double()
    b_te = anchor([g] * len(te["body_pos"]), te["body_pos"].float()).double()
    yi = torch.nonzero((mask > 0.5).expand_as(tr["target_pos"][0]).reshape(-1)).squeeze(1)
    xi = torch.nonzero(tr["body_pos"].reshape(len(b_tr), -1).abs().amax(0) > 0).squeeze(1)
    x, xh = tr["body_pos"].reshape(len(b_tr), -1)[:, xi], te["body_pos"].reshape(len(b_te), -1)[:, xi]
    y = (tr["target_pos"] - b_tr).reshape(len(b_tr), -1)[:, yi]
    mx, my = x.mean(0), y.mean(0)
    vx = torch.linalg.svd(x - mx, full_matrices=False)[2]
    vy = torch.linalg.svd(y - my, full_matrices=False)[2]
    k = min(32, len(vx), len(vy))  # a small dataset has fewer frames than components
    vx, vy = vx[:k], vy[:k]
    z, zh, gc = (x - mx) @ vx.T, (xh - mx) @ vx.T, (y - my) @ vy.T
    one = torch.ones(len(z), 1, dtype=z.dtype)

    def ridge(f: torch.Tensor, t: torch.Tensor, lam: float) -> torch.Tensor:
        s = float((f * f).sum(0).mean())
        return torch.linalg.solve(f.T @ f + lam * s * torch.eye(f.shape[1], dtype=f.dtype), f.T @ t)

    def earlier(v: torch.Tensor, clip: np.ndarray, lag: int) -> torch.Tensor:
        out = v.clone()
        for c in set(clip):
            idx = np.nonzero(clip == c)[0]
            out[idx] = v[idx[np.maximum(np.arange(len(idx)) - lag, 0)]]
        return out

    def error(coef: torch.Tensor) -> torch.Tensor:
        pred = b_te.clone().reshape(len(b_te), -1)
        pred[:, yi] += coef @ vy + my
        return (pred.reshape(b_te.shape) - te["target_pos"]).norm(dim=2)[:, pix].mean(1) * mm

    print(f"\narx: {k} body and {k} garment components over the pixel anchor (procedural / mocap)")
    static = {}
    for lam in (0.1, 1.0, 3.0):
        static[lam] = ridge(torch.cat([z, one], 1), gc, lam)
        pred = torch.cat([zh, one[:1].expand(len(zh), 1)], 1) @ static[lam]
        print(f"  static linear ridge, damping {lam:g}: {row(error(pred))}")
    first = torch.cat([zh, one[:1].expand(len(zh), 1)], 1) @ static[1.0]
    for p, dlags, lam in ((1, (1, 3, 9), 1.0), (2, (), 1.0), (2, (1, 3, 9), 0.3), (2, (1, 3, 9), 1.0),
                          (2, (1, 3, 9), 3.0), (4, (1, 3, 9), 1.0)):
        feats = ([z] + [z - earlier(z, tr["clip"], d) for d in dlags]
                 + [earlier(gc, tr["clip"], i) for i in range(1, p + 1)])
        w = ridge(torch.cat(feats + [one], 1), gc, lam)
        out = torch.zeros(len(zh), k, dtype=z.dtype)
        for c in set(te["clip"]):
            idx = np.nonzero(te["clip"] == c)[0]
            past = [first[idx[0]]] * p  # before the clip: the static ridge's first frame
            for t, i in enumerate(idx):
                f = [zh[i]] + [zh[i] - zh[idx[max(t - d, 0)]] for d in dlags] + [past[-j] for j in range(1, p + 1)]
                out[i] = torch.cat(f + [one[0]]) @ w
                past.append(out[i])
        a_ar = w[k * (1 + len(dlags)):k * (1 + len(dlags) + p)].T  # (k, p k): the autoregressive part
        comp = torch.zeros(p * k, p * k, dtype=z.dtype)
        comp[:k] = a_ar
        comp[k:, :-k] = torch.eye((p - 1) * k, dtype=z.dtype)
        rho = float(torch.linalg.eigvals(comp).abs().max())
        print(f"  ARX, {p} past garment frame(s), body changes over {list(dlags)}, damping {lam:g} "
              f"(spectral radius {rho:.2f}): {row(error(out))}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
