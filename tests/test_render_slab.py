"""Exact MIP/MinIP from the per-volume table: one tap per voxel or per z-slab, against the plan."""

import pytest
import torch

from torchstereo.render import (
    MIP_TAPS,
    Renderer,
    Rig,
    build_plan,
    build_slab_plan,
)
from torchstereo.testing import render_reference, traverse_reference

TABLE_TAPS = ("slabs", "voxels")  # "auto" is one of them (test_auto_reads_the_fewer_table_rows)

# Odd and even sides, D ≠ W, one-voxel-thin x and y, a pixel ratio that puts rays on faces.
SHAPES = [(5, 3, 7), (6, 4, 6), (8, 8, 8), (7, 5, 4), (1, 3, 5), (4, 2, 1), (9, 1, 11)]
BETAS = [0.0, 15.0, 30.0, -30.0, 45.0, 60.0, 89.9, 90.0, -90.0, 120.0]
RATIOS = [1.0, 1.5, 0.5, 0.6]


def volumes(shape, seed, batch=4, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, *shape, generator=g, dtype=dtype)


def slab_cells(slab, d, w):
    """Per ray: the z-slabs of its taps, and the (z, x) voxels they stand for (a voxel, or a
    pair (x, x + 1))."""
    out = []
    for taps, count in zip(slab.index.tolist(), slab.count.tolist(), strict=True):
        slabs, cells = [], set()
        for row in taps[:count]:
            pair, (z, x) = row >= d * w, divmod(row % (d * w), w)
            slabs.append(z)
            cells |= {(z, x), (z, x + 1)} if pair else {(z, x)}
        out.append((slabs, cells))
    return out


@pytest.mark.parametrize("shape", SHAPES, ids=str)
@pytest.mark.parametrize("method", ["mip", "minip"])
def test_table_paths_equal_the_plan_bit_for_bit(shape, method):
    """Every tap set gives the plan's float32 pixels exactly, over β (both signs, |β/2| up to
    and past 45°), pixel ratios, two and three cameras, for the whole batch and one volume."""
    v = volumes(shape, seed=sum(shape))
    for beta in BETAS:
        for ratio in RATIOS:
            if min(round(ratio * shape[1]), round(ratio * shape[2])) < 1:
                continue
            for n_cameras in (2, 3):
                rig = Rig(n_cameras=n_cameras, beta=beta, size=shape, pixel_ratio=ratio)
                reference = Renderer(rig=rig, method=method, mip_taps="plan")
                assert reference.path == "rows_pick"
                expected = reference(v)
                for taps in TABLE_TAPS:
                    r = Renderer(rig=rig, method=method, mip_taps=taps)
                    # |β/2| ≤ 45°: at most two voxels of a ray per slab, so slabs always apply
                    # (past it they apply where no ray happens to meet three).
                    if taps == "voxels" or abs(beta) <= 90.0:
                        assert r.path == f"rows_{taps}"
                    assert torch.equal(r(v), expected), (beta, ratio, n_cameras, taps)
                    assert torch.equal(r(v[1:2]), expected[1:2])


@pytest.mark.parametrize("shape", [(5, 2, 7), (6, 2, 6), (4, 2, 9)], ids=str)
def test_slab_taps_stand_for_the_voxels_the_stepping_traversal_visits(shape):
    """One tap per slab, standing for exactly the voxels of the Amanatides–Woo stepping
    (chords > 0 only: rays on a face, grazing an edge or a corner, leaving through the side)."""
    d, _, w = shape
    for beta in (0.0, 20.0, -20.0, 73.7, 90.0, -90.0):
        for ratio in (1.0, 0.5, 2.0**-0.5, 1.5):
            rig = Rig(n_cameras=2, beta=beta, size=shape, pixel_ratio=ratio)
            slab = build_slab_plan(build_plan(rig))
            assert slab is not None
            origins, directions = rig.rays()
            views = slab.index.shape[0] // rig.image_shape[1]
            origins, directions = origins[:views, 0].reshape(-1, 3), directions[:views, 0]
            for (slabs, cells), o, u in zip(
                slab_cells(slab, d, w), origins, directions.reshape(-1, 3), strict=True
            ):
                # The rows plan's rays run in the (z, x) plane, at y = 0.
                hits = traverse_reference(
                    (o[0].item(), 0.0, o[2].item()), tuple(u.tolist()), (d, 1, w)
                )
                assert cells == {divmod(flat, w) for flat, _ in hits}, (beta, ratio)
                assert len(set(slabs)) == len(slabs) <= d


def test_slabs_decline_where_a_slab_holds_three_voxels():
    # |β/2| = 60°: a ray crosses tan 60° ≈ 1.73 voxels of x per slab.
    rig = Rig(n_cameras=2, beta=120.0, size=(6, 3, 8))
    plan = build_plan(rig)
    assert build_slab_plan(plan) is None
    r = Renderer(rig=rig, mip_taps="slabs")
    assert r.path == "rows_voxels" and r.slab_plan is None
    v = volumes((6, 3, 8), seed=3)
    assert torch.equal(r(v), Renderer(rig=rig, mip_taps="plan")(v))
    with pytest.raises(ValueError, match="exact rows plan"):
        build_slab_plan(build_plan(rig, interpolation="trilinear"))
    with pytest.raises(ValueError, match="exact rows plan"):
        build_slab_plan(build_plan(Rig(beta=30.0, size=6, axis=(1, 1, 0))))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(beta=30.0, axis=(1, 1, 0)),
        dict(beta=20.0, projection="perspective"),
    ],
    ids=["axis110", "perspective"],
)
def test_other_rigs_keep_the_plan(kwargs):
    rig = Rig(size=(5, 4, 6), **kwargs)
    v = volumes((5, 4, 6), seed=4, dtype=torch.float64)
    for taps in MIP_TAPS:
        r = Renderer(rig=rig, mip_taps=taps)
        assert r.path == "rays_pick"
        torch.testing.assert_close(r(v)[0], render_reference(v[0], rig), rtol=0, atol=0)


def test_auto_reads_the_fewer_table_rows():
    """``auto`` takes slabs when their taps and the pairs computed, D·(W − 1) rows, are fewer
    than the rows of one tap per voxel: at 32³, from β ≈ 50° for two cameras, sooner for more."""
    for n_cameras, beta, expected in (
        (2, 30.0, "rows_voxels"),
        (2, 90.0, "rows_slabs"),
        (5, 30.0, "rows_slabs"),
        (2, 0.0, "rows_voxels"),
    ):
        rig = Rig(n_cameras=n_cameras, beta=beta, size=32)
        plan = build_plan(rig)
        slab = build_slab_plan(plan)
        fewer = slab.index.numel() + 32 * 31 < plan.index[..., 0].numel()
        assert Renderer(rig=rig).path == ("rows_slabs" if fewer else "rows_voxels") == expected


def test_table_paths_in_float64_integers_and_chunks():
    shape = (7, 5, 9)
    rig = Rig(n_cameras=2, beta=60.0, size=shape, pixel_ratio=1.5)
    v = volumes(shape, seed=5, batch=7, dtype=torch.float64)
    reference = Renderer(rig=rig, mip_taps="plan")
    for taps in ("slabs", "voxels"):
        one = Renderer(rig=rig, mip_taps=taps, chunk_bytes=1)
        assert torch.equal(one(v), reference(v))
        assert torch.equal(Renderer(rig=rig, mip_taps=taps)(v), reference(v))
        ints = torch.randint(-5, 6, (3, *shape), generator=torch.Generator().manual_seed(6))
        got = Renderer(rig=rig, mip_taps=taps)(ints)
        assert got.dtype == torch.float32 and torch.equal(got, reference(ints))


def test_volumes_that_require_grad_render_through_the_plan():
    rig = Rig(n_cameras=2, beta=90.0, size=(5, 3, 6))
    v = volumes((5, 3, 6), seed=7, dtype=torch.float64)
    grads = []
    for taps in ("slabs", "plan"):
        x = v.clone().requires_grad_()
        out = Renderer(rig=rig, mip_taps=taps)(x)
        assert torch.equal(out, Renderer(rig=rig, mip_taps="plan")(v))
        out.sum().backward()
        grads.append(x.grad)
    assert torch.equal(grads[0], grads[1]) and grads[0].sum() > 0


def test_bad_mip_taps_raise_naming_the_choices():
    with pytest.raises(ValueError, match=r"mip_taps must be one of \('auto', 'slabs'"):
        Renderer(rig=Rig(size=4), mip_taps="pairs")
