"""The ray lattice and the ray store."""

import numpy as np
import pytest

from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice, RayStore


def test_index_and_coords_round_trip_on_paper_scale_lattice():
    lattice = RayLattice(21, 85, 525, 840)
    assert lattice.size == 21 * 85 * 525 * 840 == 787_185_000
    rng = np.random.default_rng(0)
    index = rng.integers(0, lattice.size, 1000)
    coords = lattice.coords(index)
    assert np.array_equal(lattice.index(*coords), index)
    assert lattice.index(0, 20, 84, 524, 839) == lattice.size - 1


def test_view_offsets_are_centred():
    lattice = RayLattice(3, 4, 2, 2)
    nu_y, nu_x = lattice.view_offsets(np.array([0, 1, 2]), np.array([0, 1, 3]))
    assert np.allclose(nu_y, [-1, 0, 1]) and np.allclose(nu_x, [-1.5, -0.5, 1.5])


def test_view_indices_cover_one_view_row_major():
    lattice = RayLattice(2, 3, 4, 5)
    index = lattice.view_indices(0, 1, 2)
    _, vy, vx, y, x = lattice.coords(index)
    assert np.all(vy == 1) and np.all(vx == 2)
    assert np.array_equal(y * 5 + x, np.arange(20))


@pytest.mark.parametrize("bad", [0, -1, 2.5])
def test_lattice_rejects_nonpositive_sizes(bad):
    with pytest.raises(InputError, match="views_x"):
        RayLattice(1, bad, 4, 4)


def test_check_rejects_indices_outside():
    with pytest.raises(InputError, match="outside"):
        RayLattice(1, 1, 2, 2).check(np.array([4]))


def test_ray_store_lookup_across_pending_blocks_and_flush():
    store = RayStore(channels=2)
    store.add(np.array([7, 3]), np.array([[7, 7], [3, 3]], dtype=np.float32))
    store.add(np.array([11]), np.array([[11, 11]], dtype=np.float32))
    found, values = store.lookup(np.array([3, 5, 11, 7]))
    assert found.tolist() == [True, False, True, True]
    assert values[:, 0].tolist() == [3, 0, 11, 7]
    store.flush()
    assert store.keys.tolist() == [3, 7, 11] and len(store) == 3
    assert store.values[:, 1].tolist() == [3, 7, 11]
    assert store.contains(np.array([11, 12])).tolist() == [True, False]
