"""``skinfree motion``: import real motion capture (BVH, AMASS) onto anny, inspect and preview motion clips."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError


def _import_kw(a: argparse.Namespace) -> dict:
    return dict(map_path=a.map, fps=a.fps, start=a.start, end=a.end, ramp_s=a.ramp, rest_frame=a.rest_frame,
                arm_clearance=a.arm_clearance)


def _print_warnings(caught) -> None:
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)


def _resolve(a: argparse.Namespace, body):
    """The clip named by ``a.clip`` with mocap import warnings printed as ``warning:`` lines."""
    from skinfree.motion.importer import resolve_clip

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clip, report = resolve_clip(a.clip, body, **_import_kw(a))
    _print_warnings(caught)
    return clip, report


def _cmd_import(a: argparse.Namespace) -> int:
    from skinfree.body import get_body
    from skinfree.motion.importer import import_motion, save_imported

    if Path(a.out).suffix.lower() != ".npz":
        raise SkinfreeError(f"--out must be a .npz file, got {a.out}")
    body = get_body()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clip, report = import_motion(a.file, body, name=a.name, **_import_kw(a))
    _print_warnings(caught)
    save_imported(clip, report, a.out)
    print(f"{a.out}: {clip.num_frames} frames ({report.ramp_frames} ramp-in) at {clip.fps:g} fps, "
          f"{clip.num_frames / clip.fps:.2f} s, map {report.map_name}")
    if a.bones:
        print(report.format_bones())
    for line in report.lines():
        print(line)
    return 0


def _cmd_info(a: argparse.Namespace) -> int:
    from skinfree.body import get_body
    from skinfree.motion.importer import is_mocap_source, motion_info

    body = get_body() if is_mocap_source(a.clip) else None  # a motion-capture source is retargeted and measured
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lines = motion_info(a.clip, body, **_import_kw(a))
    _print_warnings(caught)
    for line in lines:
        print(line, file=sys.stderr if line.startswith("warning: ") else sys.stdout)
    return 0


def _cmd_preview(a: argparse.Namespace) -> int:
    import torch

    from skinfree.body import get_body
    from skinfree.viz.meshplot import save_preview

    if not a.frame and a.num_frames < 1:
        raise SkinfreeError(f"--num-frames must be at least 1, got {a.num_frames}")
    body = get_body()
    clip, _ = _resolve(a, body)
    t = clip.num_frames
    idx = a.frame if a.frame else sorted(set(np.linspace(0, t - 1, a.num_frames).round().astype(int).tolist()))
    bad = [i for i in idx if not 0 <= i < t]
    if bad:
        raise SkinfreeError(f"clip {clip.name} has {t} frames; frame {bad[0]} does not exist")
    faces = body.faces.numpy()
    out = Path(a.out)
    verts = body.forward(torch.as_tensor(clip.poses[idx]), torch.as_tensor(clip.root_translation[idx])).vertices.numpy()
    none_v, none_f = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)  # body only
    panels = [(f"{clip.name}\nframe {i} ({i / clip.fps:.2f} s)", v, faces, none_v, none_f) for i, v in zip(idx, verts)]
    png = out / f"{clip.name}.png"
    save_preview(png, panels)
    print(png)
    if a.mp4:
        print(_write_video(body, clip, out / f"{clip.name}.mp4"))
    return 0


def _write_video(body, clip, path: Path, size: tuple[int, int] = (320, 480)) -> Path:
    """Front and side views of the posed body, one frame per clip frame, H.264, written atomically."""
    import torch

    from skinfree.io import atomic_path
    from skinfree.viz.meshplot import BODY_COLOR
    from skinfree.viz.zbuffer import OrthoView

    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise SkinfreeError("writing .mp4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg)") from None
    verts = []
    for i in range(0, clip.num_frames, 128):
        o = body.forward(torch.as_tensor(clip.poses[i : i + 128]), torch.as_tensor(clip.root_translation[i : i + 128]))
        verts.append(o.vertices.numpy())
    verts = np.concatenate(verts)
    faces = body.faces.numpy()
    pw, ph = size
    views = ("front", "side")
    cams = [OrthoView(v, *OrthoView.bounds(v, [verts]), height=ph, width=pw) for v in views]
    color = np.asarray(BODY_COLOR)
    with atomic_path(path) as tmp:
        writer = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=clip.fps, codec="libx264",
                                    pixelformat="yuv420p", macro_block_size=16, ffmpeg_log_level="error")
        try:
            for k in range(clip.num_frames):
                img = np.full((ph, pw * len(cams), 3), 255, np.uint8)
                for c, cam in enumerate(cams):
                    img[:, c * pw : (c + 1) * pw] = cam.render([(cam.raster(verts[k], faces, cull_back=True), color)])
                writer.append_data(img)
        finally:
            writer.close()
    return path


def _add_import_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--map", help="YAML joint map (source joint: anny bone), or a built-in map's name (mixamo, "
                   "daz_poser, character_creator, smpl_bvh, cmu_motionbuilder, ...; a name with a path separator or "
                   ".yaml suffix is a file); default: the built-in map that fits the joint names")
    p.add_argument("--rest-frame", type=int, metavar="N",
                   help="source frame (from 0) in which the rig stands in its rest pose (T- or A-pose), for rigs "
                   "whose all-zero pose is none; default: the zero pose")
    p.add_argument("--arm-clearance", type=float, default=0.02, metavar="M",
                   help="metres of gap kept between forearms and trunk by turning the upper arms (0: off)")
    p.add_argument("--fps", type=float, default=30.0, help="output frame rate (resampled)")
    p.add_argument("--start", type=float, help="window start, seconds of the source clip")
    p.add_argument("--end", type=float, help="window end, seconds of the source clip")
    p.add_argument("--ramp", type=float, default=0.5, help="seconds of blend from the rest pose before the window")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``skinfree motion import|info|preview``."""
    from skinfree.motion.importer import builtin_mocap_names

    names = ", ".join(builtin_mocap_names())
    m = sub.add_parser("motion", help="import motion capture (BVH, AMASS) onto anny; inspect and preview clips")
    msub = m.add_subparsers(dest="motion_command", metavar="SUBCOMMAND", required=True)

    i = msub.add_parser("import", help="retarget a .bvh / AMASS .npz / DeepMimic .txt / built-in clip onto anny "
                        "and save a clip .npz")
    i.add_argument("file", help=f"a .bvh file, an AMASS .npz, a DeepMimic .txt or a built-in clip ({names}); "
                   "append ~mirror for its left/right mirror image, ~speed0.8 to play it at 0.8x speed")
    i.add_argument("--out", type=Path, required=True, help="clip file to write (.npz)")
    i.add_argument("--name", help="clip name (default: the file stem)")
    i.add_argument("--bones", action="store_true", help="also print the retarget error per bone")
    _add_import_args(i)
    i.set_defaults(func=_cmd_import)

    n = msub.add_parser("info", help="frames, fps, duration, source, retarget and twist error of a motion")
    n.add_argument("clip", help="a clip .npz, or a .bvh / AMASS .npz / DeepMimic .txt / built-in clip, which is "
                   "retargeted (with the options below) and measured")
    _add_import_args(n)
    n.set_defaults(func=_cmd_info)

    p = msub.add_parser("preview", help="PNG (front and side) of the posed body at evenly spaced or chosen frames")
    p.add_argument("clip", help="a clip .npz (or a .bvh / AMASS .npz / DeepMimic .txt / built-in clip, imported "
                   "on the fly)")
    p.add_argument("--out", type=Path, required=True, help="folder for CLIP.png (and CLIP.mp4)")
    p.add_argument("--frame", type=int, action="append", help="frame index (repeatable)")
    p.add_argument("--num-frames", type=int, default=5, help="evenly spaced frames when --frame is not given")
    p.add_argument("--mp4", action="store_true", help="also write a video of the whole clip")
    _add_import_args(p)
    p.set_defaults(func=_cmd_preview)
