"""Which motion ``skinfree predict`` animates the garment with: a dataset clip, a motion file, motion capture or a
procedural generator."""

from __future__ import annotations

from skinfree.body.base import BodyModel
from skinfree.data.dataset import GarmentDataset
from skinfree.data.generate import clip_motion, motion_record
from skinfree.errors import SkinfreeError
from skinfree.motion import MotionClip
from skinfree.motion.importer import import_motion, is_mocap_source


def resolve_motion(spec: str, dataset: GarmentDataset | None, body: BodyModel, num_frames: int, fps: float):
    """A motion from a clip id of the dataset, a motion clip ``.npz`` (all its frames), motion capture (a
    ``.bvh``, an AMASS ``.npz`` or a built-in clip like ``131_01_walk``, optionally ``@START-END`` seconds;
    retargeted at ``fps``, ``num_frames`` long without a window) or a generator name like ``walk_03``.

    Returns (MotionClip, ground-truth garment (T, N, 3) or None, body shape or None, template or None).
    """
    if dataset is not None and spec in dataset.planned_clips:
        c = dataset.load_clip(spec)
        return c.motion, c.garment_vertices, c.body_shape, c.template
    rec = motion_record(spec)
    if body.name != "anny" and not (rec["kind"] == "file" and not is_mocap_source(rec["source"])):
        # procedural motions and retargeted motion capture are made for anny's skeleton
        raise SkinfreeError(f"{spec!r} is a motion for anny; this dataset's body is {body.name}: pass one of its "
                            "clip ids or a motion .npz with its bones")
    if rec["kind"] == "file" and not is_mocap_source(rec["source"]):
        m = MotionClip.load(rec["source"])
        m.check_bones(body.bone_names)
        return m, None, None, None
    if rec["kind"] in ("mocap", "file") and rec["start"] is not None:
        m, _ = import_motion(rec["source"], body, fps=fps, start=rec["start"], end=rec["end"], name=rec["motion"])
        return m, None, None, None
    info = {**rec, "num_frames": num_frames, "fps": fps, "ramp_s": 0.5}
    return clip_motion(info, body), None, None, None
