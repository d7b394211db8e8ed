"""The clustered lumpy evaluation against the direct float64 blob sum, with tolerances from its
error bounds (float32 round-off, and the cut tail where one is cut), and its benchmark table."""

from __future__ import annotations

import math

import pytest
import torch

from torchstereo.bench import speed_vs_error
from torchstereo.random import volume_generators
from torchstereo.volumes import ClusteredLumpy
from torchstereo.volumes.clustered import TAIL_SLAB


def reference(texture: ClusteredLumpy, positions, rotations) -> torch.Tensor:
    return texture.reference(positions, rotations)


def drawn(texture: ClusteredLumpy, count: int, seed: int = 0):
    return [texture.draw_blobs(g) for g in volume_generators(seed, 0, range(count))]


@pytest.mark.parametrize(
    "params",
    [
        dict(size=(12, 14, 16), k_bar=2.0),  # Bochud's blob (β = 0.5) and its long tails
        dict(
            size=(9, 8, 7), k_bar=2.0, beta=0.8, lx=3.0, ly=1.5, lz=1.0, alpha=1.5, amplitude=-0.7
        ),
        dict(size=(8, 9, 10), beta=1.7, alpha=0.9, k_bar=3.0, n_bar=6.0),
    ],
)
def test_evaluation_within_rounding_bound_of_direct_sum(params):
    texture = ClusteredLumpy(**params)
    blobs = drawn(texture, 3)
    fast = texture.evaluate(blobs).double()
    for b, (positions, rotations) in enumerate(blobs):
        exact = reference(texture, positions, rotations)
        bound = texture.rounding_bound(positions.shape[0], float(exact.abs().max()))
        assert float((fast[b] - exact).abs().max()) <= bound


def test_clamped_paths_match_direct_sum():
    # a needle (κ = 1.6e5 asks for the clamp of dᵀ M d) and sharp blobs (exponents past 69)
    texture = ClusteredLumpy(size=(6, 7, 8), lx=40.0, ly=0.1, lz=1.0, alpha=30.0, k_bar=2.0)
    blobs = drawn(texture, 2, seed=3)
    fast = texture.evaluate(blobs).double()
    assert torch.isfinite(fast).all()
    for b, (positions, rotations) in enumerate(blobs):
        exact = reference(texture, positions, rotations)
        bound = texture.rounding_bound(positions.shape[0], float(exact.abs().max()))
        assert float((fast[b] - exact).abs().max()) <= bound


def test_sample_is_evaluate_of_draw_blobs():
    texture = ClusteredLumpy(size=10, k_bar=4.0, n_bar=8.0)
    sampled = texture.sample(range(3), seed=4, stream=1)
    blobs = [texture.draw_blobs(g) for g in volume_generators(4, 1, range(3))]
    evaluated = texture.evaluate(blobs)
    assert torch.allclose(sampled, evaluated, rtol=0, atol=1e-6 * float(evaluated.abs().max()))


def test_tail_cut_within_its_bound_and_exact_when_nothing_is_cut():
    texture = ClusteredLumpy(size=(20, 9, 10), k_bar=2.0)
    blobs = drawn(texture, 2, seed=5)
    full = texture.evaluate(blobs).double()
    radius = 6.0
    cut = texture.evaluate(blobs, tail_radius=radius).double()
    for b, (positions, rotations) in enumerate(blobs):
        exact = reference(texture, positions, rotations)
        n = positions.shape[0]
        rounding = texture.rounding_bound(n, float(exact.abs().max()))
        # blobs left out of a slab: farther than R along z from all of its planes
        error = (cut[b] - exact).abs()
        assert float(error.max()) <= texture.tail_bound(n, radius) + rounding
        # only the slabs lose blobs: the cut field is below the full one (positive blobs)
        assert float((cut[b] - full[b]).max()) <= 2 * rounding
        assert float((full[b] - cut[b]).max()) > 2 * rounding
        # a radius beyond every blob keeps them all: the full sum, summed slab by slab
        wide = texture.evaluate([(positions, rotations)], tail_radius=1e3)[0].double()
        assert float((wide - exact).abs().max()) <= rounding
    assert TAIL_SLAB < texture.shape[0]  # the cube has more than one slab


def test_tail_bound_formula():
    texture = ClusteredLumpy(amplitude=-2.0)
    expected = 7 * 2.0 * math.exp(-texture.alpha * 16.0**texture.beta / texture.lx)
    assert texture.tail_bound(7, 16.0) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("radius", [0.0, -1.0, float("nan"), float("inf"), "8"])
def test_tail_radius_checked(radius):
    texture = ClusteredLumpy(size=4, k_bar=1.0)
    with pytest.raises(ValueError, match="tail_radius"):
        texture.evaluate(drawn(texture, 1), tail_radius=radius)


def test_clustered_part_of_speed_vs_error(capsys):
    rows = speed_vs_error.main(
        ["--quick", "--size", "16", "--batch", "4", "--repeats", "1", "--parts", "clustered"]
    )["clustered"]
    assert "| setting | max |error| / std |" in capsys.readouterr().out
    assert rows[0]["max_error"] == 0.0  # the reference itself
    assert [r["tail_radius"] for r in rows[1:]] == [None, 8.0, 16.0, 32.0]
    for row in rows[1:]:
        assert row["max_error"] <= row["bound"]
        assert row["mean_error"] <= row["max_error"]
        assert row["volumes_per_s"] > 0 and row["randn_per_s"] > 0
        assert row["ratio"] == pytest.approx(row["volumes_per_s"] / row["randn_per_s"])


def test_blob_sum_at_voxel_centres_is_the_reference():
    from torchstereo.volumes._grid import axis_centres
    from torchstereo.volumes.clustered import blob_sum_at

    texture = ClusteredLumpy(size=(5, 6, 7), k_bar=2.0, amplitude=1.0)
    ((positions, rotations),) = drawn(texture, 1, seed=4)
    axes = [axis_centres(n) for n in texture.shape]
    points = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    at = blob_sum_at(
        points[::7], positions, rotations, lengths=texture.lengths, alpha=2.1, beta=0.5
    )
    expected = reference(texture, positions, rotations).reshape(-1)[::7]
    assert torch.allclose(at, expected, rtol=1e-13, atol=0)  # blobs summed in other chunks


def test_lagrange_weights_reproduce_polynomials_of_their_degree():
    from torchstereo.bench.sve_lumpy import _chebyshev, _lagrange

    knots = _chebyshev(5, -0.5, 7.5)
    x = torch.linspace(-0.5, 7.5, 17, dtype=torch.float64)
    poly = lambda t: 0.3 - 1.2 * t + 0.05 * t**3 - 0.002 * t**4  # noqa: E731
    assert torch.allclose(_lagrange(x, knots) @ poly(knots), poly(x), rtol=0, atol=1e-12)
    assert torch.allclose(_lagrange(knots, knots), torch.eye(5, dtype=torch.float64))


def test_far_field_split_is_the_direct_sum_when_every_blob_is_near_and_counts_its_work():
    from torchstereo.bench.sve_lumpy import far_field_split

    texture = ClusteredLumpy(size=(9, 8, 10), k_bar=2.0, amplitude=-0.5)
    ((positions, rotations),) = drawn(texture, 1, seed=2)
    exact = reference(texture, positions, rotations)
    near, count = far_field_split(
        texture, positions, rotations, nodes=3, near_radius=math.inf, block=4
    )
    assert torch.allclose(near, exact, rtol=1e-12, atol=0)
    assert count == positions.shape[0] * texture.numel
    # every blob far: 3 × 2 × 3 blocks of 3³ nodes each, interpolated (not exact, but close)
    far, count = far_field_split(texture, positions, rotations, nodes=3, near_radius=0.0, block=4)
    assert count == positions.shape[0] * 18 * 27
    assert 0 < float((far - exact).abs().max()) < 0.05 * float(exact.abs().max())


def test_far_field_table_of_the_clustered_part(capsys):
    argv = ["--quick", "--size", "8", "--batch", "2", "--repeats", "1", "--parts", "clustered"]
    rows = speed_vs_error.main([*argv, "--far-field"])["clustered"]
    far = [r for r in rows if "nodes" in r]
    assert [(r["nodes"], r["near_radius"]) for r in far] == [
        (6, 8.0),
        (6, 12.0),
        (7, 12.0),
        (8, 12.0),
    ]
    assert all(0 < r["work"] <= 1.0 for r in far)
    assert "| far-field setting (float64) |" in capsys.readouterr().out
