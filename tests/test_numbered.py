"""Numbered frames on disk (hwdisplay.io.numbered): ordered by number, and the errors of a bad numbering."""

from __future__ import annotations

from pathlib import Path

import pytest

from hwdisplay.errors import InputError
from hwdisplay.io.numbered import numbered


def _order(names: list[str]) -> list[str]:
    return [p.name for p in numbered([Path(n) for n in names], lambda p: p.stem, "dir", "numbered frames")]


def test_frames_are_ordered_by_number_not_by_name_and_unnumbered_ones_are_skipped():
    assert _order(["f10.exr", "f9.exr", "notes.exr", "f8.exr"]) == ["f8.exr", "f9.exr", "f10.exr"]
    assert _order(["shot_0003.exr", "shot_0002.exr"]) == ["shot_0002.exr", "shot_0003.exr"]  # any first number


@pytest.mark.parametrize(("names", "message"), [
    (["a_1.exr", "b_01.exr"], "dir: two frames numbered 1: a_1.exr, b_01.exr"),
    (["f_0.exr", "f_2.exr", "f_4.exr"], "dir: frame numbering has a gap: no frame 1 between f_0.exr and f_4.exr"),
    (["readme.exr"], "dir: no numbered frames"),
    ([], "dir: no numbered frames"),
])
def test_a_bad_numbering_is_one_clear_error(names, message):
    with pytest.raises(InputError) as error:
        _order(names)
    assert str(error.value) == message


def test_a_stray_number_like_a_date_is_a_gap_found_at_once():
    """``backup_1718200000.exr`` among ``f_0``, ``f_1``: the gap is named without building the range between."""
    with pytest.raises(InputError, match="no frame 2 between f_0.exr and backup_1718200000.exr"):
        _order(["f_0.exr", "f_1.exr", "backup_1718200000.exr"])
