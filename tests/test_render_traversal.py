"""Exact ray–voxel traversal ("voxels as boxes"): vectorised vs stepping vs dense sampling."""

import math

import pytest
import torch

from torchstereo.render import ray_box, traverse
from torchstereo.testing import traverse_reference

SHAPE = (5, 6, 7)  # (D, H, W), deliberately not a cube


def random_rays(n, seed, spread=9.0):
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, 3, generator=g, dtype=torch.float64)
    d = d / d.norm(dim=1, keepdim=True)
    o = (torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5) * spread
    return o, d


def test_vectorised_traversal_equals_stepping_reference():
    o, d = random_rays(400, seed=11)
    index, length, count = traverse(o, d, SHAPE)
    assert int((count > 0).sum()) > 200  # most rays hit
    for r in range(o.shape[0]):
        ref = traverse_reference(tuple(o[r].tolist()), tuple(d[r].tolist()), SHAPE)
        n = int(count[r])
        assert index[r, :n].tolist() == [cell for cell, _ in ref]
        torch.testing.assert_close(
            length[r, :n],
            torch.tensor([c for _, c in ref], dtype=torch.float64).reshape(n),
            rtol=0,
            atol=1e-12,
        )
        assert (index[r, n:] == -1).all() and (length[r, n:] == 0).all()


def test_traversal_equals_dense_sampling_of_the_segment():
    o, d = random_rays(200, seed=5)
    index, length, count = traverse(o, d, SHAPE)
    t_enter, t_exit, hit = ray_box(o, d, SHAPE)
    step = 1e-3
    extent = torch.tensor([SHAPE[2], SHAPE[1], SHAPE[0]], dtype=torch.float64)
    for r in torch.nonzero(hit).flatten().tolist():
        n_steps = int(math.floor(float(t_exit[r] - t_enter[r]) / step))
        t = float(t_enter[r]) + (torch.arange(n_steps, dtype=torch.float64) + 0.5) * step
        p = o[r] + extent / 2 + t[:, None] * d[r]
        cell = torch.floor(p).long()
        flat = (cell[:, 2] * SHAPE[1] + cell[:, 1]) * SHAPE[2] + cell[:, 0]
        sampled = torch.unique_consecutive(flat).tolist()
        exact = index[r, : int(count[r])].tolist()
        chords = length[r, : int(count[r])].tolist()
        # Every sampled voxel is on the exact list, in the same order ...
        it = iter(exact)
        assert all(any(s == e for e in it) for s in sampled)
        # ... and every voxel whose chord is longer than two sampling steps was sampled.
        assert {e for e, c in zip(exact, chords, strict=True) if c > 2 * step} <= set(sampled)


def test_chords_add_up_to_the_segment():
    o, d = random_rays(300, seed=2)
    _, length, _ = traverse(o, d, SHAPE)
    t_enter, t_exit, hit = ray_box(o, d, SHAPE)
    chord = torch.where(hit, t_exit - t_enter, torch.zeros_like(t_exit))
    torch.testing.assert_close(length.sum(dim=1), chord, rtol=0, atol=1e-12)


def test_axis_aligned_ray_visits_a_column_front_to_back():
    # A camera at +z looks along −z: the first voxel is the slice z = D − 1.
    o = torch.tensor([[0.5 - 3.5 + 2, 0.5 - 3 + 4, 0.0]], dtype=torch.float64)  # x = 2, y = 4
    d = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
    index, length, count = traverse(o, d, SHAPE)
    d_, h, w = SHAPE
    assert int(count[0]) == d_
    assert index[0].tolist() == [(k * h + 4) * w + 2 for k in reversed(range(d_))]
    assert torch.equal(length[0], torch.ones(d_, dtype=torch.float64))


def test_ray_on_a_shared_face_belongs_to_the_positive_side():
    # x = 0 in world coordinates is the face between voxel columns 3 and 4 of W = 8.
    o = torch.tensor([[0.0, 0.25, 0.0]], dtype=torch.float64)
    d = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
    index, _, count = traverse(o, d, (2, 2, 8))
    assert int(count[0]) == 2
    assert (index[0] % 8).tolist() == [4, 4]
    # On the far face x = W/2 the ray is outside the half-open cube.
    index, _, count = traverse(o + torch.tensor([4.0, 0, 0], dtype=torch.float64), d, (2, 2, 8))
    assert int(count[0]) == 0


def test_missing_rays_have_no_voxels():
    o = torch.tensor([[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
    index, length, count = traverse(o, d, SHAPE)
    assert count.tolist() == [0, SHAPE[1]]
    assert traverse_reference((10.0, 0.0, 0.0), (0.0, 0.0, -1.0), SHAPE) == []


def test_bad_ray_shapes_raise():
    with pytest.raises(ValueError, match="origins"):
        traverse(torch.zeros(4, 2), torch.zeros(4, 2), SHAPE)
    with pytest.raises(ValueError, match="shape"):
        traverse(torch.zeros(4, 3), torch.ones(4, 3), (0, 2, 2))


def _hard_rays() -> tuple[torch.Tensor, torch.Tensor]:
    """Random rays plus the cases a plane window could get wrong: axis-parallel rays, rays on
    voxel faces and through edges, rays starting inside the cube, far-away eyes, misses."""
    o, d = random_rays(300, seed=21)
    g = torch.Generator().manual_seed(22)
    on_faces = torch.randint(-3, 4, (60, 3), generator=g).to(torch.float64)
    parallel = torch.eye(3, dtype=torch.float64).repeat(20, 1) * torch.tensor(
        [[1.0], [-1.0]]
    ).repeat(30, 1)
    diagonal = torch.tensor([[1.0, 1.0, 1.0], [1.0, -1.0, 0.0]], dtype=torch.float64).repeat(30, 1)
    inside = (torch.rand(60, 3, generator=g, dtype=torch.float64) - 0.5) * 4.0
    far = torch.randn(60, 3, generator=g, dtype=torch.float64) * 1e3
    towards = -far + torch.randn(60, 3, generator=g, dtype=torch.float64)
    origins = torch.cat([o, on_faces, on_faces, inside, far])
    directions = torch.cat([d, parallel, diagonal, d[:60], towards])
    return origins, directions


@pytest.mark.parametrize("shape", [SHAPE, (1, 6, 7), (5, 1, 1), (9, 9, 9)])
def test_the_plane_window_gives_the_all_planes_result_bit_for_bit(shape):
    from torchstereo.render.traversal import CHORD_EPS, _traverse_chunk

    o, d = _hard_rays()
    windowed = _traverse_chunk(o, d, shape, CHORD_EPS)
    every_plane = _traverse_chunk(o, d, shape, CHORD_EPS, windowed=False)
    count = every_plane[2]
    assert torch.equal(windowed[2], count) and int((count > 0).sum()) > 50
    width = max(1, int(count.max()))
    for a, b in zip(windowed[:2], every_plane[:2], strict=True):
        assert torch.equal(a[:, :width], b[:, :width])
        assert a.dtype == b.dtype


@pytest.mark.parametrize(
    "kw",
    [
        dict(beta=30.0, projection="perspective"),
        dict(beta=40.0, axis=(1.0, 1.0, 0.0)),
        dict(beta=20.0, axis=(0.0, 0.0, 1.0), pixel_ratio=1.5),
    ],
)
def test_chunks_of_different_widths_join_into_the_one_table(monkeypatch, kw):
    from torchstereo.render import Rig
    from torchstereo.render import traversal as module
    from torchstereo.render.plan import _rays, unique_rotations

    rig = Rig(n_cameras=2, size=(7, 9, 11), **kw)
    o, d = _rays(rig, unique_rotations(rig)[0], False)
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    whole = traverse(o, d, rig.volume_shape)
    monkeypatch.setattr(module, "_MAX_TABLE", 200)  # many chunks, each its own window width
    chunked = traverse(o, d, rig.volume_shape)
    for a, b in zip(whole, chunked, strict=True):
        assert torch.equal(a, b)
    original = module._traverse_chunk
    monkeypatch.setattr(
        module, "_traverse_chunk", lambda *a, **k: original(*a, **k, windowed=False)
    )
    for a, b in zip(whole, traverse(o, d, rig.volume_shape), strict=True):
        assert torch.equal(a, b)
