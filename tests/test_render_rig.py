"""Cameras of S (Ω1–Ω4, Eq. 12–13): angles, rotations, pixel grid, rays, bad input."""

import math

import pytest
import torch

from torchstereo.render import Rig, rotation_matrix


def test_stereo_angles_split_beta():
    assert Rig(n_cameras=2, beta=30.0).angles.tolist() == [15.0, -15.0]
    assert Rig(n_cameras=3, beta=20.0).angles.tolist() == [10.0, 0.0, -10.0]
    assert Rig(n_cameras=5, beta=40.0).angles.tolist() == [20.0, 10.0, 0.0, -10.0, -20.0]
    assert Rig(n_cameras=1).angles.tolist() == [0.0]


def test_rotation_about_y_is_design_matrix():
    theta = 15.0
    c, s = math.cos(math.radians(theta)), math.sin(math.radians(theta))
    expected = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)
    rig = Rig(beta=2 * theta)
    torch.testing.assert_close(rig.rotations[0], expected, rtol=0, atol=1e-15)
    torch.testing.assert_close(rig.rotations[1], expected.T, rtol=0, atol=1e-15)


def test_rotation_is_orthonormal_right_handed_for_any_axis():
    g = torch.Generator().manual_seed(3)
    for _ in range(10):
        axis = torch.randn(3, generator=g, dtype=torch.float64)
        theta = float(torch.rand(1, generator=g) * 360 - 180)
        r = rotation_matrix((axis / axis.norm()).tolist(), theta)
        torch.testing.assert_close(r @ r.T, torch.eye(3, dtype=torch.float64), atol=1e-14, rtol=0)
        assert abs(float(torch.linalg.det(r)) - 1.0) < 1e-14
        # The axis is left alone.
        torch.testing.assert_close(r @ (axis / axis.norm()), axis / axis.norm(), atol=1e-14, rtol=0)


def test_quarter_turns_are_exact_permutations():
    r = rotation_matrix((0.0, 1.0, 0.0), 90.0)
    assert torch.equal(r, torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=torch.float64))
    r = rotation_matrix((1.0, 0.0, 0.0), -180.0)
    assert torch.equal(r, torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64)))


@pytest.mark.parametrize("ratio, shape", [(1.0, (32, 32)), (2.0, (64, 64)), (0.5, (16, 16))])
def test_pixel_grid_follows_design(ratio, shape):
    rig = Rig(size=32, pixel_ratio=ratio)
    assert rig.image_shape == shape
    u, v = rig.pixel_coordinates()
    i = torch.arange(shape[1], dtype=torch.float64)
    j = torch.arange(shape[0], dtype=torch.float64)
    torch.testing.assert_close(u[0], (i + 0.5) / ratio - 16, rtol=0, atol=1e-12)
    torch.testing.assert_close(v[:, 0], (j + 0.5) / ratio - 16, rtol=0, atol=1e-12)


def test_non_integer_pixel_ratio_keeps_image_centred():
    rig = Rig(size=(8, 10, 10), pixel_ratio=0.3)
    assert rig.image_shape == (3, 3)
    u, _ = rig.pixel_coordinates()
    torch.testing.assert_close(u[0], torch.tensor([-10 / 3, 0.0, 10 / 3], dtype=torch.float64))


def test_orthographic_rays_eq13():
    rig = Rig(size=8, beta=30.0)
    w = rig.camera_directions()
    assert torch.equal(w, torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).expand_as(w))
    origins, directions = rig.rays()
    # World direction is R·(0, 0, −1): −(third column of R).
    for c in range(2):
        torch.testing.assert_close(directions[c, 3, 4], -rig.rotations[c][:, 2], rtol=0, atol=0)


def test_perspective_rays_eq12():
    rig = Rig(size=16, projection="perspective", fov=40.0, distance=50.0)
    u, v = rig.pixel_coordinates()
    scale = math.tan(math.radians(20.0)) / 8.0
    un, vn = u * scale, v * scale
    norm = torch.sqrt(un**2 + vn**2 + 1)
    expected = torch.stack([un / norm, vn / norm, -1 / norm], dim=-1)
    torch.testing.assert_close(rig.camera_directions(), expected, rtol=0, atol=1e-15)
    origins, _ = rig.rays()
    torch.testing.assert_close(
        origins[0, 0, 0], torch.tensor([0.0, 0.0, 50.0], dtype=torch.float64), rtol=0, atol=0
    )


def test_default_perspective_passes_through_image_plane():
    rig = Rig(size=16, projection="perspective", beta=10.0)
    assert rig.distance == 64.0
    assert rig.fov == pytest.approx(math.degrees(2 * math.atan(8 / 64)))
    q = rig.camera_depth_points(torch.tensor([0.0]))[0]
    u, v = rig.pixel_coordinates()
    torch.testing.assert_close(q[..., 0], u, rtol=0, atol=1e-12)
    torch.testing.assert_close(q[..., 1], v, rtol=0, atol=1e-12)


def test_rows_separable():
    assert Rig(beta=30.0).rows_separable
    assert Rig(beta=30.0, axis=(0, -2, 0)).rows_separable
    assert Rig(beta=0.0, axis=(1, 1, 0)).rows_separable
    assert not Rig(beta=30.0, axis=(1, 1, 0)).rows_separable
    assert not Rig(beta=30.0, projection="perspective").rows_separable


def test_zero_axis_allowed_only_without_rotation():
    # The paper's Eq. (28) writes Ω4 = [0, 0, 0] with β = 0.
    rig = Rig(beta=0.0, axis=(0, 0, 0))
    assert torch.equal(rig.rotations, torch.eye(3, dtype=torch.float64).expand(2, 3, 3))


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(n_cameras=0), "n_cameras"),
        (dict(n_cameras=2.0), "n_cameras"),
        (dict(beta=float("nan")), "beta"),
        (dict(beta=float("inf")), "beta"),
        (dict(beta="wide"), "beta"),
        (dict(n_cameras=1, beta=10.0), "beta"),
        (dict(axis=(0, 0, 0), beta=10.0), "axis"),
        (dict(axis=(0, 1)), "axis"),
        (dict(axis=(0, float("nan"), 1)), "axis"),
        (dict(projection="fisheye"), "projection"),
        (dict(pixel_ratio=0.0), "pixel_ratio"),
        (dict(pixel_ratio=-1.0), "pixel_ratio"),
        (dict(pixel_ratio=float("nan")), "pixel_ratio"),
        (dict(pixel_ratio=0.01, size=8), "pixel_ratio"),
        (dict(size=0), "size"),
        (dict(size=(4, 4)), "size"),
        (dict(size=(4, 4, 2.5)), "size"),
        (dict(distance=10.0), "distance"),
        (dict(fov=30.0), "fov"),
        (dict(projection="perspective", distance=10.0, size=32), "distance"),
        (dict(projection="perspective", fov=180.0), "fov"),
        (dict(projection="perspective", fov=0.0), "fov"),
    ],
)
def test_bad_rig_raises_naming_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Rig(**kwargs)


@pytest.mark.parametrize(
    "size, shape",
    [(5, (5, 5, 5)), ((3, 4, 5), (3, 4, 5)), ([3, 4, 5], (3, 4, 5)), (torch.tensor(4), (4,) * 3)],
)
def test_every_stage_reads_sizes_alike(tmp_path, size, shape):
    """Rig, backgrounds, signals, stored volumes and the configuration share one size parser."""
    import functools

    import numpy as np
    from omegaconf import OmegaConf

    from torchstereo.config import ConfigError, make_signal
    from torchstereo.volumes import FileVolumes, Gaussian3D, WhiteNoise

    path = tmp_path / "v.npy"
    np.save(path, np.random.default_rng(0).normal(size=(2, *shape)).astype(np.float32))
    assert Rig(size=size).volume_shape == shape
    assert WhiteNoise(size=size).shape == Gaussian3D(size=size).shape == shape
    assert FileVolumes(path=path, size=size).shape == shape
    listed = OmegaConf.create({"size": list(shape)}).size if isinstance(size, list) else size
    assert make_signal(size=listed).size == shape
    for bad in (0, (4, 4), (4, 4, 2.5), True, "16", 2.0, (1, True, 3)):
        for build in (Rig, WhiteNoise, Gaussian3D, functools.partial(FileVolumes, path=path)):
            with pytest.raises(ValueError, match=r"size must be (a )?positive"):
                build(size=bad)
        with pytest.raises(ConfigError, match=r"size must be (a )?positive"):
            make_signal(size=bad)
