"""Readers that turn the field's simulated-garment data sets (VTO, CLOTH3D) into skinfree datasets."""

from skinfree.data.importers.common import ImportOptions, import_dataset

READERS = ("vto", "cloth3d")


def get_reader(name: str):
    """The reader of data set format ``name`` (one of :data:`READERS`)."""
    from skinfree.errors import SkinfreeError

    if name == "vto":
        from skinfree.data.importers.vto import VTOReader

        return VTOReader()
    if name == "cloth3d":
        from skinfree.data.importers.cloth3d import Cloth3DReader

        return Cloth3DReader()
    raise SkinfreeError(f"unknown data set format {name!r} (known: {', '.join(READERS)})")


__all__ = ["READERS", "ImportOptions", "get_reader", "import_dataset"]
