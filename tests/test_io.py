"""skinfree.io reads: a missing or unreadable file is a one-line SkinfreeError that names it."""

from __future__ import annotations

import pytest

from skinfree.errors import SkinfreeError
from skinfree.io import read_bytes, read_text


def test_reads_return_the_contents_and_name_the_file_in_their_errors(tmp_path):
    f = tmp_path / "a.txt"
    f.write_bytes(b"x\r\ny\xff")
    assert read_bytes(f) == b"x\r\ny\xff"
    assert read_text(f, encoding="utf-8", errors="replace") == "x\ny\ufffd"  # as Path.read_text decodes
    with pytest.raises(SkinfreeError, match=r"^joint map .*nope\.yaml does not exist$"):
        read_text(tmp_path / "nope.yaml", "joint map")
    with pytest.raises(SkinfreeError, match=r"^cannot read .*: Is a directory$"):
        read_bytes(tmp_path)
