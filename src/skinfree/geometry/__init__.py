"""Geometry every stage shares: mesh edges and normals, the body frame, and the body's signed distance.

:mod:`skinfree.geometry.sdf` (warp) is not imported here, so importing the package stays cheap.
"""

from skinfree.geometry.frames import (
    directions_from_body_frame,
    directions_to_body_frame,
    from_body_frame,
    to_body_frame,
)
from skinfree.geometry.mesh import face_edges, mesh_edges, neighbour_mean, vertex_normals

__all__ = [
    "directions_from_body_frame",
    "directions_to_body_frame",
    "face_edges",
    "from_body_frame",
    "mesh_edges",
    "neighbour_mean",
    "to_body_frame",
    "vertex_normals",
]
