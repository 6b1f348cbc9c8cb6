"""3D multimodal fusion (paper §3.3): transferred position/normal images -> deformed garment vertices."""

from skinfree.fusion.fuse import PRESETS, FusionConfig, FusionResult, Fuser, fuse  # noqa: F401
