"""`skinfree render`'s function: the images of one frame as PNGs plus a contact sheet."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from render_testutil import make_dataset
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.render.frame_images import render_frame_images


def test_render_frame_writes_eight_pngs_and_a_contact_sheet(tmp_path):
    root = make_dataset(tmp_path / "ds", frames=2)
    cid = GarmentDataset(root).clip_ids("test")[0]
    paths = render_frame_images(root, cid, 1, tmp_path / "out", image_size=40)
    names = [p.name for p in paths]
    assert len(paths) == 9 and names[-1] == "contact_sheet.png" and len(set(names)) == 9
    for view in ("front", "back"):
        for kind in ("body_pos", "body_nrm", "target_pos", "target_nrm"):
            assert f"{view}_{kind}.png" in names
    for p in paths[:-1]:
        img = np.asarray(Image.open(p))
        assert img.shape == (40, 40, 3) and img.dtype == np.uint8
        fg = img.any(-1)
        assert 0.1 < fg.mean() < 1.0, f"{p.name}: {fg.mean():.2f} of the image is foreground"
        assert img[fg].std() > 5, f"{p.name} is flat"
    sheet = np.asarray(Image.open(paths[-1]))
    assert sheet.shape[0] > 2 * 40 and sheet.shape[1] > 6 * 40
    with pytest.raises(SkinfreeError, match="frames 0..1"):
        render_frame_images(root, cid, 2, tmp_path / "out", image_size=40)
    with pytest.raises(SkinfreeError, match="no clip 'nope'"):
        render_frame_images(root, "nope", 0, tmp_path / "out", image_size=40)
    (tmp_path / "file").write_text("x")
    with pytest.raises(SkinfreeError, match="not a folder"):
        render_frame_images(root, cid, 0, tmp_path / "file", image_size=40)
