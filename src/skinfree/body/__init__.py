"""Parametric body models behind one interface (:class:`BodyModel`)."""

from skinfree.body.anny_body import AnnyBody, get_body
from skinfree.body.base import BodyModel, BodyOutput
from skinfree.body.smpl_body import SmplBody

__all__ = ["AnnyBody", "BodyModel", "BodyOutput", "SmplBody", "get_body"]
