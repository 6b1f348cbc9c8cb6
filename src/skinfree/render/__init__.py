"""The fixed-template renderer f_r (paper §3.1): cameras, exact raster, attribute rendering, encodings
and the image dataset (the body frame and vertex normals are in :mod:`skinfree.geometry`)."""

from skinfree.render.cameras import Camera, front_back_cameras
from skinfree.render.encoding import PositionEncoding, decode_normals, encode_normals
from skinfree.render.raster import DegenerateTriangleWarning, TemplateRaster, rasterize_template
from skinfree.render.renderer import AttributeRenderer, VertexSamples

__all__ = [
    "AttributeRenderer",
    "Camera",
    "DegenerateTriangleWarning",
    "PositionEncoding",
    "TemplateRaster",
    "VertexSamples",
    "decode_normals",
    "encode_normals",
    "front_back_cameras",
    "rasterize_template",
]

from skinfree.render.image_dataset import FrameImageDataset, RenderCache, render_body_images  # noqa: E402

__all__ += ["FrameImageDataset", "RenderCache", "render_body_images"]
