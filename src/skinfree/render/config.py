"""What the renderer f_r is asked for: image size and camera framing, one home for every stage."""

from __future__ import annotations

from dataclasses import dataclass

from skinfree.errors import SkinfreeError
from skinfree.render.cameras import FOV_DEG, IMAGE_SIZE, MARGIN


@dataclass
class RenderConfig:
    """The images a run trains and predicts on (saved in ``RUN/config.json``; ``RUN/dataset.json``
    records what the run's images were rendered with).

    Attributes:
        image_size: square image side in pixels, front and back view alike; the networks accept only this size.
        fov_deg: full field of view of both cameras, degrees.
        margin: free border around the nearest-fitting garment, a fraction of the image half-size.
    """

    image_size: int = IMAGE_SIZE
    fov_deg: float = FOV_DEG
    margin: float = MARGIN

    def validate(self) -> None:
        """Raise :class:`SkinfreeError` for settings no camera can be built from."""
        if self.image_size <= 0:
            raise SkinfreeError(f"render.image_size must be positive, got {self.image_size}")
        if not 0.0 < self.fov_deg < 170.0:
            raise SkinfreeError(f"render.fov_deg must be in (0, 170), got {self.fov_deg}")
        if not 0.0 <= self.margin < 0.5:
            raise SkinfreeError(f"render.margin must be in [0, 0.5), got {self.margin}")
