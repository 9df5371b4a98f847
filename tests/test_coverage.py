"""Coverage of every layer pixel by the adaptive sample set (issue 18 B): ``LayerStack.coverage_rays`` against a
brute-force count of crossings over the whole of small lattices, the loop's use of it after each stratified batch
(``--coverage``), and its gain in quality."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import pytest

from hwdisplay.cli import main
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.layers import SPARSE_REACH, LayerStack
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize

#: (lattice, depths, layer_scale): two layers at scale 1, 0.5 and 2, a multilayer stack, and two frames.
STACKS = [(RayLattice(5, 7, 11, 13), (0.8, -0.8), 1.0), (RayLattice(5, 7, 11, 13), (0.25, -1.6), 0.5),
          (RayLattice(5, 7, 11, 13), (0.8, -0.3), 2.0), (RayLattice(3, 5, 9, 10), (1.3, 0.4, 0.0, -0.7), 0.7),
          (RayLattice(3, 3, 8, 9, frames=2), (0.6, -0.6), 1.0)]
SMALL = "builtin:planes?views_y=9&views_x=9&height=24&width=32&depth=0.8"


def brute_force(stack: LayerStack) -> list[np.ndarray]:
    """The layer pixel every ray of the lattice crosses (``crossings`` over all of it)."""
    return stack.crossings(np.arange(stack.lattice.size))


def sparse(stack: LayerStack) -> list[np.ndarray]:
    """Per layer, its sparsely reached pixels from a brute-force count: reach above 0 and below
    ``SPARSE_REACH`` x the median reach of the layer's reached pixels."""
    out = []
    for crossed in brute_force(stack):
        reach = np.bincount(crossed, minlength=stack.pixels)
        out.append((reach > 0) & (reach < SPARSE_REACH * np.median(reach[reach > 0])))
    return out


def random_set(size: int, share: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(size, int(size * share), replace=False))


@pytest.mark.parametrize(("lattice", "depths", "scale"), STACKS)
def test_reach_counts_the_rays_through_each_layer_pixel(lattice, depths, scale):
    stack = LayerStack(lattice, depths, scale)
    for crossed, reach in zip(brute_force(stack), stack.reach(), strict=True):
        assert np.array_equal(np.bincount(crossed, minlength=stack.pixels), reach)


@pytest.mark.parametrize(("lattice", "depths", "scale"), STACKS)
def test_fused_crossings_are_the_numpy_formula(lattice, depths, scale, monkeypatch):
    """The numba kernel against the numpy path, on every ray (in order, shuffled, repeated, in a block, strided, one
    0-d index) and on depths and scales whose crossings fall on half pixels (0.5, 0.25: rounding half to even) and
    off the layer."""
    stacks = [LayerStack(lattice, depths, scale), LayerStack(lattice, (0.5, -0.25), 0.5)]
    rng = np.random.default_rng(1)
    indices = [np.arange(lattice.size), rng.permutation(lattice.size), rng.integers(0, lattice.size, (7, 9)),
               np.zeros(0, dtype=np.int64), np.int64(lattice.size - 1), np.array(3, dtype=np.int32),
               np.asfortranarray(rng.integers(0, lattice.size, (4, 5)))[:, ::2]]
    fused = [[stack.crossings(index) for index in indices] for stack in stacks]
    monkeypatch.setattr("hwdisplay.displays.kernels.numba", None)
    for stack, crossed in zip(stacks, fused, strict=True):
        for index, kernel in zip(indices, crossed, strict=True):
            for a, b in zip(kernel, stack.crossings(index), strict=True):
                assert a.shape == b.shape == index.shape and a.dtype == b.dtype and np.array_equal(a, b)


@pytest.mark.parametrize(("lattice", "depths", "scale"), STACKS)
@pytest.mark.parametrize("share", [0.0, 0.003, 0.2, 1.0])
def test_touched_pixels_are_numpys_unique_of_the_crossings(lattice, depths, scale, share):
    stack = LayerStack(lattice, depths, scale)
    index = np.random.default_rng(3).permutation(lattice.size)[: int(lattice.size * share)]
    for (touched, of_ray), crossed in zip(stack.touched(index), stack.crossings(index), strict=True):
        unique, inverse = np.unique(crossed, return_inverse=True)
        assert np.array_equal(touched, unique) and np.array_equal(of_ray, inverse.ravel())
        assert of_ray.dtype == np.intp and np.array_equal(touched[of_ray], crossed)


@pytest.mark.parametrize(("lattice", "depths", "scale"), STACKS)
@pytest.mark.parametrize("draws", [4, 0])  # 0: every pixel's rays enumerated
def test_coverage_rays_reach_every_under_sampled_sparse_pixel_and_no_other(lattice, depths, scale, draws,
                                                                           monkeypatch):
    monkeypatch.setattr("hwdisplay.displays.layers.COVERAGE_DRAWS", draws)
    stack = LayerStack(lattice, depths, scale)
    keys, held = random_set(lattice.size, 0.05, 1), random_set(lattice.size, 0.3, 2)
    new = stack.coverage_rays(keys, 2, np.random.default_rng(3), lambda index: np.isin(index, held))
    assert new.size and np.array_equal(new, np.unique(new))
    assert not np.isin(new, keys).any() and not np.isin(new, held).any()  # excluded rays never returned
    free = ~np.isin(np.arange(lattice.size), np.concatenate([keys, held]))
    serves = np.zeros(new.size, dtype=bool)
    for depth, crossed, thin in zip(depths, brute_force(stack), sparse(stack), strict=True):
        hits = np.bincount(crossed[keys], minlength=stack.pixels)
        fillable = (hits < 2) & thin & (np.bincount(crossed[free], minlength=stack.pixels) > 0)
        assert np.all(np.bincount(crossed[new], minlength=stack.pixels)[fillable] >= 1)
        serves |= (hits < 2)[crossed[new]] & thin[crossed[new]]
        if depth == 0:  # a layer at the zero plane: every pixel reached alike, none sparse
            assert not thin.any()
    assert serves.all()  # each ray goes through some under-sampled, sparsely reached pixel


@pytest.mark.parametrize(("lattice", "depths", "scale"), STACKS)
def test_well_reached_interior_pixels_get_no_coverage_rays(lattice, depths, scale):
    """One layer, no samples: every pixel is under-covered, yet exactly the sparse pixels get one ray each and the
    interior (reach at least half the median), most of the layer, none (a ray crosses one pixel of one layer)."""
    stack = LayerStack(lattice, depths[:1], scale)
    crossed, thin = brute_force(stack)[0], sparse(stack)[0]
    interior = ~thin & (np.bincount(crossed, minlength=stack.pixels) > 0)
    assert thin.any() and interior.sum() > thin.sum()
    new = stack.coverage_rays(np.zeros(0, dtype=np.int64), 2, np.random.default_rng(0))
    assert np.array_equal(np.bincount(crossed[new], minlength=stack.pixels), thin.astype(np.int64))


def test_coverage_rays_are_seeded_and_uniform_over_a_pixel():
    lattice, depths, scale = STACKS[1]
    stack = LayerStack(lattice, depths, scale)
    keys = random_set(lattice.size, 0.1, 4)
    draw = [stack.coverage_rays(keys, 2, np.random.default_rng(seed)) for seed in (7, 7, 8)]
    assert np.array_equal(draw[0], draw[1]) and not np.array_equal(draw[0], draw[2])
    stack = LayerStack(RayLattice(3, 3, 6, 7, frames=2), depths[1:], scale)  # -1.6: the margins are sparse
    crossed = brute_force(stack)[0]
    reach = np.where(sparse(stack)[0], np.bincount(crossed, minlength=stack.pixels), 0)
    through = np.flatnonzero(crossed == np.argmax(reach))  # the rays of the most reached sparse pixel
    assert through.size == 8
    others = np.setdiff1d(np.arange(stack.lattice.size), through)  # every other layer pixel is covered
    rng = np.random.default_rng(5)
    picks = np.concatenate([np.intersect1d(stack.coverage_rays(others, 1, rng), through)
                            for _ in range(40 * through.size)])
    counts = np.bincount(np.searchsorted(through, picks), minlength=through.size)
    assert picks.size == 40 * through.size and counts.min() > 15 and counts.max() < 70  # ~Binomial mean 40


def test_coverage_rays_of_a_paper_scale_lattice_never_cross_the_lattice():
    """85 × 21 views of 840 × 525 pixels (787 M rays): nearly every layer pixel under a sparse sample set is
    under-covered; every sparsely reached one gets a ray, and they come in a few tens of MB (crossing the lattice
    would take 6.3 GB)."""
    stack = LayerStack(RayLattice(21, 85, 525, 840), (0.5, -0.5))
    keys = np.unique(np.random.default_rng(0).integers(0, stack.lattice.size, 20_000))
    tracemalloc.start()
    new = stack.coverage_rays(keys, 2, np.random.default_rng(1))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 96 * 2**20
    thin = 0
    for crossed, reach in zip(stack.crossings(np.concatenate([keys, new])), stack.reach(), strict=True):
        sparse_pixels = (reach > 0) & (reach < SPARSE_REACH * np.median(reach[reach > 0]))  # the outer margins
        assert np.bincount(crossed, minlength=stack.pixels)[sparse_pixels].min() >= 1
        thin += int(sparse_pixels.sum())
    assert 0 < new.size <= thin < stack.pixels  # two layers: rays for 29 % of their pixels, not for all


def test_coverage_rays_off_and_on_a_display_without_layers():
    stack = LayerStack(*STACKS[0][:2])
    assert stack.coverage_rays(np.zeros(0, dtype=np.int64), 0, np.random.default_rng(0)).size == 0
    display = MultilayerDisplay(STACKS[3][0], STACKS[3][1])
    keys = random_set(display.lattice.size, 0.05, 0)
    assert np.array_equal(display.coverage_rays(keys, 2, np.random.default_rng(1)),
                          display.stack.coverage_rays(keys, 2, np.random.default_rng(1)))
    with pytest.raises(InputError, match="coverage"):
        SynthesisOptions(coverage=-1).check()


def run(coverage: int, seed: int = 0, **options):
    scene = open_scene(SMALL)
    display = DualLayerDisplay(scene.lattice, 3, scene.depth_range(), seed=seed)
    return synthesize(scene, display, SynthesisOptions(coverage=coverage, seed=seed, **options))


def test_a_default_adaptive_run_leaves_no_sparsely_reached_layer_pixel_under_two_samples():
    result = run(2)
    assert result.options.coverage == 2 and result.stop_reason == "converged"
    stack, lattice = result.display.stack, result.display.lattice
    free = ~np.isin(np.arange(lattice.size), result.validation_index)
    for crossed, thin in zip(brute_force(stack), sparse(stack), strict=True):
        possible = np.minimum(np.bincount(crossed[free], minlength=stack.pixels), 2)
        assert thin.any()
        assert np.all(np.bincount(crossed[result.sample_index], minlength=stack.pixels)[thin] >= possible[thin])
    assert not np.isin(result.sample_index, result.validation_index).any()


def test_coverage_gains_on_a_small_light_field_at_a_tenth_of_the_rays():
    """9 × 9 views of 32 × 24, layers at ±0.8, rank 3, 10 % of the rays (measured, seeds 0/1/2: 18.75/18.58/18.71 dB
    without, 19.05/19.00/18.95 with: +0.29/+0.42/+0.24 dB; covering every layer pixel, not the sparse ones alone,
    gave 19.32/19.35/19.42 here, while at 25 % the two tie: 20.75/20.48/20.80 against 20.59/20.59/20.79)."""
    plain, covered = (run(c, ray_budget=0.1, evaluate="final") for c in (0, 2))
    assert covered.psnr_db > plain.psnr_db + 0.15
    assert covered.summary()["rays_rendered"] <= int(0.1 * plain.display.lattice.size)


def test_a_run_with_coverage_rays_is_reproducible_from_its_seed():
    first, again = (run(2, ray_budget=0.1, evaluate="final") for _ in range(2))
    assert np.array_equal(first.sample_index, again.sample_index) and first.psnr_db == again.psnr_db
    assert not np.array_equal(first.sample_index, run(2, seed=1, ray_budget=0.1).sample_index)


def test_the_chains_and_uniform_sampling_stay_as_the_paper_has_them():
    for options in ({"sampler": "metropolis"}, {"method": "uniform"}):
        plain, covered = (run(c, ray_budget=0.05, **options) for c in (0, 2))
        assert np.array_equal(plain.sample_index, covered.sample_index)


def test_synth_takes_and_records_coverage(tmp_path):
    out = tmp_path / "result"
    assert main(["synth", "--scene", "builtin:planes?views_y=5&views_x=5&height=16&width=24", "--out", str(out),
                 "--quiet", "--layer-depths=0.15,-0.15", "--ray-budget", "0.2", "--coverage", "3"]) == 0
    assert json.loads((out / "result.json").read_text())["options"]["coverage"] == 3
