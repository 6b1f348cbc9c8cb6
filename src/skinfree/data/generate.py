"""Generate a dataset: build templates, plan clips, simulate each (resumable, parallel, shardable)."""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import platform
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import torch

from skinfree.body import get_body
from skinfree.config import config_from_dict
from skinfree.data.dataset import (DATASET_FORMAT, DATASET_VERSION, GarmentDataset, check_output_folder, clip_id,
                                   make_output_folder, read_manifest)
from skinfree.data.presets import GarmentSpec, Preset, get_preset
from skinfree.data.realism import update_realism
from skinfree.errors import SimulationFailed, SkinfreeError
from skinfree.garments.builtin import builtin_names, make_builtin
from skinfree.garments.fitting import refit_template
from skinfree.garments.importer import MESH_SUFFIXES, import_garment
from skinfree.garments.template import GarmentTemplate, template_path
from skinfree.io import atomic_save_npz, atomic_write_json, remove_stale_temps
from skinfree.motion import MotionClip, builtin_mocap_names, builtin_mocap_path, generate_motion, import_motion
from skinfree.motion.generators import parse_motion_name
from skinfree.motion.importer import is_mocap_source
from skinfree.motion.variants import split_variant, variant_suffix
from skinfree.sim.cloth import SimConfig, drape, simulate
from skinfree.threads import single_thread


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("skinfree", "anny", "newton", "warp-lang", "torch", "numpy", "trimesh"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def parse_shard(spec: str | None) -> tuple[int, int]:
    """``"i/n"`` (0 <= i < n) -> (i, n); None -> (0, 1)."""
    if spec is None:
        return 0, 1
    try:
        i, n = (int(x) for x in spec.split("/"))
    except ValueError:
        raise SkinfreeError(f"--shard must look like i/n (e.g. 0/4), got {spec!r}") from None
    if n < 1 or not 0 <= i < n:
        raise SkinfreeError(f"--shard {spec}: need 0 <= i < n")
    return i, n


def garment_spec_from_arg(arg: str, preset: Preset | None = None) -> GarmentSpec:
    """``--garment`` value: a built-in name or a mesh file path; a built-in keeps the simulation settings
    ``preset`` gives that garment."""
    if arg in builtin_names():
        own = next((g.sim for g in preset.garments if g.name == arg), {}) if preset is not None else {}
        return GarmentSpec(arg, arg, sim=dict(own))
    p = Path(arg)
    if p.suffix.lower() in MESH_SUFFIXES or p.exists():
        return GarmentSpec(p.stem, "file", path=str(p.resolve()))
    raise SkinfreeError(f"unknown garment {arg!r}: not a built-in ({', '.join(builtin_names())}) nor a mesh file")


def _file_digest(path: str) -> str:
    p = Path(path)
    if not p.exists():
        raise SkinfreeError(f"garment mesh {p} does not exist")
    return hashlib.sha256(p.read_bytes()).hexdigest()[:16]


def motion_record(spec: str) -> dict:
    """What a preset's motion entry asks for.

    ``spec`` is a procedural name (``walk_03``, ``dance_07_a135`` for 1.35x the amplitude), a window of a
    built-in mocap clip (``131_01_walk@1.0-3.5``, seconds), or a motion file (``.bvh``, AMASS ``.npz``, a
    DeepMimic ``.txt``, an imported clip ``.npz``), optionally windowed the same way (``path/to/clip.bvh@2-5``).
    Motion capture takes variant suffixes before the window: ``humanoid3d_walk~mirror@0-1.967`` (the left/right
    mirror image), ``~speed0.8`` (played at 0.8x speed; the window counts in the variant's time).

    Returns {"motion": clip-name part, "kind", "seed", "amplitude", "source", "start", "end"}, and "mirror",
    "speed" for a variant.
    """
    base, at, window = spec.partition("@")
    start = end = None
    if at:
        try:
            a, b = (float(x) for x in window.split("-"))
        except ValueError:
            raise SkinfreeError(f"motion {spec!r}: a window is <start s>-<end s>, e.g. {base}@1.0-3.5") from None
        if not 0 <= a < b:
            raise SkinfreeError(f"motion {spec!r}: the window needs 0 <= start < end")
        start, end = a, b
    clip, mirror, speed = split_variant(base)
    variant = {"mirror": mirror, "speed": speed} if clip != base else {}
    suffix = variant_suffix(mirror, speed)
    window_name = "" if not at else f"@{start:g}-{end:g}"
    if clip in builtin_mocap_names():
        return {"motion": clip + suffix + window_name, "kind": "mocap", "seed": 0, "amplitude": 1.0,
                "source": clip, "start": start, "end": end, **variant}
    p = Path(clip)
    if p.suffix.lower() in (".bvh", ".npz") or p.exists():
        if not p.exists():
            raise SkinfreeError(f"motion file {p} does not exist")
        if variant and not is_mocap_source(p):
            raise SkinfreeError(f"motion {spec!r}: ~mirror and ~speed apply to motion capture, not to {p.name}")
        return {"motion": p.stem + suffix + window_name, "kind": "file", "seed": 0, "amplitude": 1.0,
                "source": str(p.resolve()), "start": start, "end": end, **variant}
    if variant:
        raise SkinfreeError(f"motion {spec!r}: ~mirror and ~speed apply to mocap clips and motion files")
    if at:
        raise SkinfreeError(f"motion {spec!r}: only mocap clips and motion files take a window")
    kind, seed, amp = parse_motion_name(spec)
    return {"motion": spec, "kind": kind, "seed": seed, "amplitude": amp, "source": None, "start": None,
            "end": None}


@dataclass
class Plan:
    """Everything that defines a dataset's content (its hash tells datasets apart)."""

    preset: Preset

    def clips(self) -> dict[str, dict]:
        p = self.preset
        out = {}
        for g in p.garments:
            for sid in p.body_shapes:
                for split, motions in (("train", p.train_motions), ("val", p.val_motions), ("test", p.test_motions)):
                    for m in motions:
                        rec = motion_record(m)
                        out[clip_id(g.name, sid, rec["motion"])] = {
                            "template": g.name,
                            "shape_id": sid,
                            **rec,
                            "split": split,
                            "num_frames": p.num_frames,
                            "fps": p.fps,
                            "ramp_s": p.ramp_s,
                        }
        return out

    def digest(self) -> str:
        d = self.preset.to_dict()
        for g in d["garments"]:
            if not g["sim"]:
                del g["sim"]  # datasets made before garments had their own settings keep their digest
            if g["path"]:
                g["path"] = _file_digest(g["path"])  # content, not location, defines the dataset
        if not d["val_motions"]:
            del d["val_motions"]  # datasets made before the validation split keep their digest
        for key in ("train_motions", "val_motions", "test_motions"):
            if key in d:
                d[key] = [_motion_digest(m) for m in d[key]]
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _motion_digest(spec: str) -> str:
    rec = motion_record(spec)
    if rec["kind"] != "file":
        return spec
    suffix = variant_suffix(rec.get("mirror", False), rec.get("speed", 1.0))
    return f"{_file_digest(rec['source'])}{suffix}@{rec['start']}-{rec['end']}"


def clip_motion(info: dict, body):
    """The anny :class:`~skinfree.motion.MotionClip` of a planned clip, exactly ``num_frames`` long."""
    n, fps, ramp = info["num_frames"], info["fps"], info.get("ramp_s", 0.5)
    kind = info["kind"]
    if kind in ("mocap", "file"):
        src = builtin_mocap_path(info["source"]) if kind == "mocap" else Path(info["source"])
        if src.suffix.lower() == ".npz" and not is_mocap_source(src):
            clip = MotionClip.load(src)
            clip.check_bones(body.bone_names)
        else:
            start = info.get("start") or 0.0
            end = info.get("end")
            if end is None:
                end = start + (n - 1) / fps - ramp
            clip, _ = import_motion(src, body, fps=fps, start=start, end=end, ramp_s=ramp, name=info["motion"],
                                    mirror=info.get("mirror", False), speed=info.get("speed", 1.0))
        if clip.num_frames < n:
            raise SkinfreeError(
                f"motion {info['motion']!r} gives {clip.num_frames} frames at {fps:g} fps, the dataset needs {n} "
                "(use a longer window)"
            )
        return MotionClip(info["motion"], clip.poses[:n], clip.root_translation[:n], fps, list(clip.bone_names))
    return generate_motion(kind, body.bone_names, num_frames=n, fps=fps, seed=info["seed"], ramp_s=ramp,
                           amplitude=info.get("amplitude", 1.0), name=info["motion"])


def _build_template(spec: GarmentSpec, body, shape0: np.ndarray, p: Preset) -> GarmentTemplate:
    if spec.builtin == "file":
        tpl = import_garment(spec.path, body, shape0, name=spec.name, loose=bool(spec.loose))
    else:
        tpl = make_builtin(spec.builtin, body, shape0, **spec.kwargs)
    tpl.name = spec.name
    if p.drape_s > 0:
        # the template is the garment as it hangs at rest, folds included
        t0 = time.perf_counter()
        tpl = drape(tpl, body.rest_vertices(shape0).numpy(), body.faces.numpy(), seconds=p.drape_s,
                    fps=p.fps, config=SimConfig(substeps=p.substeps))
        print(f"draped {spec.name} ({tpl.num_vertices} vertices) in {time.perf_counter() - t0:.0f} s")
    return tpl


def build_templates(plan: Plan, out: Path) -> dict[str, dict]:
    """Build (or reuse) every template; templates are fitted to the first body shape of the preset."""
    body = get_body()
    shape0 = np.asarray(next(iter(plan.preset.body_shapes.values())), np.float32)
    p = plan.preset
    info = {}
    for spec in p.garments:
        path = template_path(out, spec.name)
        if path.exists():
            tpl = GarmentTemplate.load(path)
        else:
            with single_thread():  # the same template on any machine, at any load
                tpl = _build_template(spec, body, shape0, p)
            tpl.save(path)
        info[spec.name] = {
            "garment_type": tpl.garment_type,
            "num_vertices": tpl.num_vertices,
            "num_faces": int(len(tpl.faces)),
            "num_pins": int(len(tpl.pins)),
            "loose": bool(tpl.loose),
            "source": spec.path or f"builtin:{spec.builtin}",
            "fabric": tpl.fabric,
            "draped": tpl.rest_shape is not None,
        }
    return info


def write_manifest(plan: Plan, out: Path, templates: dict[str, dict]) -> dict:
    """Write manifest.json, or check the one there describes the same dataset."""
    mpath = out / "manifest.json"
    digest = plan.digest()
    if mpath.exists():
        return read_manifest(out, digest)
    clips = plan.clips()
    p = plan.preset
    own = {g.name: dict(g.sim) for g in p.garments if g.sim}
    manifest = {
        "format": DATASET_FORMAT,
        "version": DATASET_VERSION,
        "plan_digest": digest,
        "preset": p.to_dict(),
        "body": "anny",
        "body_shapes": p.body_shapes,
        "templates": templates,
        "clips": clips,
        "split": {
            s: sorted(c for c, i in clips.items() if i["split"] == s) for s in ("train", "val", "test")
        },
        "sim": SimConfig(settle_frames=p.settle_frames, substeps=p.substeps).to_dict(),
        **({"sim_templates": own} if own else {}),
        "versions": _versions(),
        "seeds": {c: i["seed"] for c, i in clips.items()},
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    atomic_write_json(mpath, manifest)
    return manifest


def simulate_clip(root: str, cid: str, on_frame=None) -> dict:
    """Simulate one planned clip of the dataset at ``root`` and write it atomically.

    Returns a status dict: {"clip", "status": "done"|"failed", "frames", "seconds", "error"?}.
    """
    torch.set_num_threads(1)
    ds = GarmentDataset(root)
    info = ds.planned_clips[cid]
    remove_stale_temps(ds.clip_path(cid))  # one worker owns a clip, so what is there is a killed run's
    body = ds.body()
    shape = ds.body_shape(info["shape_id"])
    motion = clip_motion(info, body)
    bo = body.forward(torch.from_numpy(motion.poses), torch.from_numpy(motion.root_translation), shape)
    tpl = ds.template(info["template"])
    if info["shape_id"] != next(iter(ds.manifest["body_shapes"])):
        tpl = refit_template(tpl, body, shape)
    cfg = SimConfig(**ds.sim_settings(info["template"]))
    try:
        res = simulate(tpl, bo.vertices.numpy(), body.faces.numpy(), motion.fps, cfg, on_frame=on_frame, name=cid,
                       root_translation=motion.root_translation, collision_faces=collision_faces(body, cfg))
    except SimulationFailed as e:
        atomic_write_json(ds.failed_path(cid), {"clip": cid, "error": str(e)})
        return {"clip": cid, "status": "failed", "frames": 0, "seconds": 0.0, "error": str(e)}
    atomic_save_npz(
        ds.clip_path(cid),
        garment_vertices=res.vertices.astype(np.float32),
        poses=motion.poses,
        root_translation=motion.root_translation,
        fps=np.array(motion.fps),
        bone_names=np.array(motion.bone_names),
        body_shape=np.asarray(shape, np.float32),
        sim_seconds=np.array(res.seconds),
        **{f"q_{k}": v for k, v in res.quality.items()},
    )
    ds.failed_path(cid).unlink(missing_ok=True)
    return {"clip": cid, "status": "done", "frames": motion.num_frames, "seconds": res.seconds}


def collision_faces(body, cfg) -> np.ndarray:
    """(F', 3) the body triangles the cloth collides with under ``cfg`` (a :class:`SimConfig`): all of them,
    or all but the hands' (``collide_hands`` off)."""
    faces = body.faces.numpy()
    return faces if cfg.collide_hands else faces[~body.hand_faces()]


def _worker(args):
    root, cid = args
    try:
        return simulate_clip(root, cid)
    except SkinfreeError as e:
        return {"clip": cid, "status": "failed", "frames": 0, "seconds": 0.0, "error": str(e)}


def generate(
    preset: str | Preset,
    out: str | os.PathLike,
    *,
    garment: str | None = None,
    jobs: int = 1,
    shard: str | None = None,
    retry_failed: bool = False,
    progress: bool = True,
    train_motions: list[str] | None = None,
    test_motions: list[str] | None = None,
    val_motions: list[str] | None = None,
) -> dict:
    """Generate (or complete) a dataset at ``out``.

    Finished clips are skipped, so an interrupted run picks up where it stopped; every file is written
    atomically, so no clip is ever partial. ``jobs`` > 1 simulates clips in parallel processes; ``shard``
    ``"i/n"`` takes only every n-th clip starting at i, so n machines can share the work. ``train_motions`` /
    ``val_motions`` / ``test_motions`` replace the preset's motions (see :func:`motion_record` for the forms).

    Returns a summary {"done": [...], "failed": {clip: error}, "skipped": n, "seconds": s}.
    """
    p = _chosen_preset(preset, garment, train_motions, val_motions, test_motions)
    if jobs < 1:
        raise SkinfreeError(f"--jobs must be at least 1, got {jobs}")
    si, sn = parse_shard(shard)
    out = Path(out)
    check_output_folder(out)
    plan = Plan(p)
    make_output_folder(out)
    if (out / "manifest.json").exists():
        write_manifest(plan, out, {})  # raises if it is another dataset, before any work
    templates = build_templates(plan, out)
    write_manifest(plan, out, templates)
    ds = GarmentDataset(out)
    mine = [c for k, c in enumerate(sorted(ds.planned_clips)) if k % sn == si]
    todo = _turns([c for c in mine if not ds.clip_path(c).exists()
                   and (retry_failed or not ds.failed_path(c).exists())], ds)
    summary = {"done": [], "failed": {}, "skipped": len(mine) - len(todo), "seconds": 0.0}
    t0 = time.perf_counter()
    _simulate_clips(ds, todo, jobs, progress, summary)
    summary["seconds"] = time.perf_counter() - t0
    if ds.clip_ids():
        update_realism(out, stale_only=True)  # garments without finished clips are skipped
    return summary


def _chosen_preset(preset: str | Preset, garment: str | None, train_motions: list[str] | None,
                   val_motions: list[str] | None, test_motions: list[str] | None) -> Preset:
    """The preset with the garment and motions asked for in place of its own, checked before any work."""
    p = get_preset(preset) if isinstance(preset, str) else preset
    if garment is not None:
        p.garments = [garment_spec_from_arg(garment, p)]
    if train_motions:
        p.train_motions = list(train_motions)
    if test_motions:
        p.test_motions = list(test_motions)
    if val_motions:
        p.val_motions = list(val_motions)
    for m in p.train_motions + p.val_motions + p.test_motions:
        motion_record(m)  # a bad motion name fails here, before any work
    for g in p.garments:
        try:
            config_from_dict(SimConfig, g.sim)  # an unknown key or a wrong type fails here, before any work
        except SkinfreeError as e:
            raise SkinfreeError(f"garment {g.name!r}'s simulation settings: {e}") from None
    return p


def _turns(todo: list[str], ds: GarmentDataset) -> list[str]:
    """``todo`` with the garments taking turns, so an interrupted run has clips of every garment (and realism
    figures for each)."""
    rank: dict[str, int] = {}
    order = {}
    for c in todo:
        t = ds.planned_clips[c]["template"]
        order[c] = (rank.get(t, 0), t)
        rank[t] = rank.get(t, 0) + 1
    return sorted(todo, key=order.__getitem__)


def _simulate_clips(ds: GarmentDataset, todo: list[str], jobs: int, progress: bool, summary: dict) -> None:
    """Simulate the clips ``todo`` of ``ds`` (in ``jobs`` processes), recording each in ``summary``."""
    from tqdm import tqdm

    total_frames = sum(ds.planned_clips[c]["num_frames"] for c in todo)
    bar = tqdm(total=total_frames, unit="frame", desc="simulating", disable=not progress, dynamic_ncols=True)

    def record(r):
        if r["status"] == "done":
            summary["done"].append(r["clip"])
        else:
            summary["failed"][r["clip"]] = r["error"]
            bar.write(f"clip {r['clip']} failed: {r['error']}")

    try:
        if jobs == 1 or len(todo) <= 1:
            for c in todo:
                bar.set_postfix_str(c)
                record(simulate_clip(str(ds.root), c, on_frame=lambda _i: bar.update(1)))
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(jobs, len(todo))) as pool:
                for r in pool.imap_unordered(_worker, [(str(ds.root), c) for c in todo]):
                    bar.update(ds.planned_clips[r["clip"]]["num_frames"])
                    bar.set_postfix_str(r["clip"])
                    record(r)
    finally:
        bar.close()
