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


def test_numbered_names_sort_by_number_wherever_frames_are_listed(tmp_path):
    """``frame_2`` before ``frame_10``: the HDR frames of a folder, and the stray frame folders an animation's
    record check names, are listed by number, not as strings."""
    import numpy as np

    from hwdisplay.io.hdr_targets import numbered_exrs
    from hwdisplay.io.images import write_exr
    from hwdisplay.io.numbered import natural_key
    from hwdisplay.io.schema import check_animation_record

    assert sorted(["frame_10", "frame_2", "frame_1"], key=natural_key) == ["frame_1", "frame_2", "frame_10"]
    for n in range(11):
        write_exr(tmp_path / f"frame_{n}.exr", np.full((2, 2, 3), n, dtype=np.float32))
    assert [Path(f).name for f in numbered_exrs(tmp_path)] == [f"frame_{n}.exr" for n in range(11)]
    result = tmp_path / "anim"
    for name in ("frame_10", "frame_2"):
        (result / "frames" / name).mkdir(parents=True)
    with pytest.raises(InputError, match="holds frame_2, frame_10, not only the frame folders 000 to 001"):
        check_animation_record({"display": "dual-layer", "frames": 2}, result / "result.json")
