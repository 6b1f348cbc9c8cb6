"""Body motions: clips (pose tensors + fps), procedural generators and motion-capture import (BVH, AMASS)."""

from skinfree.motion.clip import MotionClip
from skinfree.motion.generators import generate_motion, motion_names, parse_motion_spec
from skinfree.motion.importer import builtin_mocap_names, builtin_mocap_path, import_motion
from skinfree.motion.retarget import RetargetReport

__all__ = [
    "MotionClip",
    "RetargetReport",
    "builtin_mocap_names",
    "builtin_mocap_path",
    "generate_motion",
    "import_motion",
    "motion_names",
    "parse_motion_spec",
]
