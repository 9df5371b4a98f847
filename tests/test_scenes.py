"""Built-in procedural scenes, the renderer protocol and scene specifications."""

import numpy as np
import pytest

from hwdisplay.errors import InputError
from hwdisplay.scenes import open_scene


def test_render_counts_each_ray_once_and_caches():
    scene = open_scene("builtin:planes?views_y=3&views_x=3&height=8&width=10")
    first = scene.render(np.array([5, 9, 5, 2]))
    assert scene.rays_rendered == 3 and scene.render_calls == 1
    again = scene.render(np.array([2, 9, 40]))
    assert scene.rays_rendered == 4
    assert np.array_equal(again[:2], first[[3, 1]])
    assert np.array_equal(scene.reference(np.array([40])), again[2:])
    assert scene.rays_rendered == 4  # reference renders are not counted


def test_render_gives_the_same_radiance_for_rays_in_order_or_not():
    spec = "builtin:planes?views_y=3&views_x=3&height=8&width=10"
    ordered, shuffled = open_scene(spec), open_scene(spec)
    index = np.arange(0, ordered.lattice.size, 3)
    order = np.random.default_rng(0).permutation(index.size)
    assert np.array_equal(shuffled.render(index[order]), ordered.render(index)[order])
    assert np.array_equal(ordered.render(index[:7]), shuffled.reference(index[:7]))  # from the cache, in order
    assert ordered.rays_rendered == shuffled.rays_rendered == index.size


def test_render_takes_rays_of_any_shape_as_reference_does():
    scene = open_scene("builtin:planes?views_y=3&views_x=3&height=8&width=10")
    for index in (np.int64(3), np.array([[1, 2, 3]]), np.array([[4], [5]])):  # one ray, a row, a column
        assert np.array_equal(scene.render(index), scene.reference(np.ravel(index)))
    assert scene.rays_rendered == 5 and scene.render_calls == 3  # ray 3 once


def test_procedural_scene_is_exact_and_has_parallax():
    scene = open_scene("builtin:planes?views_y=1&views_x=5&height=48&width=64&depth=2")
    lat = scene.lattice
    left = scene.reference(lat.view_indices(0, 0, 0)).reshape(48, 64, 3)
    right = scene.reference(lat.view_indices(0, 0, 4)).reshape(48, 64, 3)
    assert left.min() >= 0 and left.max() <= 1
    assert not np.array_equal(left, right)  # views differ: there is parallax
    # the background (disparity -2) shifts by -2 px per view step: 16 px between the outer views
    row = 2  # a row near the top edge that sees only the background checkerboard
    assert np.array_equal(left[row, 16:], right[row, :-16])


def test_slice2d_has_one_row_of_views_and_pixels():
    scene = open_scene("builtin:slice2d?views=32&width=100")
    assert scene.lattice.shape == (1, 1, 32, 1, 100)


def test_grey_scene():
    scene = open_scene("builtin:slice2d?views=4&width=8&channels=1")
    assert scene.render(np.arange(32)).shape == (32, 1)


@pytest.mark.parametrize("spec, message", [
    ("builtin:nope", r"unknown built-in scene 'nope' \(known: planes, slice2d, edges, moving, cornell\)"),
    ("builtin:planes?colour=red", "unknown option 'colour'"),
    ("builtin:planes?width=abc", "not a valid int"),
    ("builtin:planes?width=0", "positive integer"),
    ("builtin:planes?depth=nan", "finite"),
    ("builtin:planes?channels=2", "channels must be 1 or 3"),
    ("builtin:planes?width", "malformed options"),
])
def test_bad_specifications_name_the_problem(spec, message):
    with pytest.raises(InputError, match=message):
        open_scene(spec)
