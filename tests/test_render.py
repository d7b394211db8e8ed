"""The visualization operator S (Eq. 8–16): known answers for every method and backend."""

import math
import re

import pytest
import torch

import torchstereo.render._kernels as _kernels
from torchstereo.render import (
    LINEAR_METHODS,
    MAXIMUM,
    METHODS,
    MINIMUM,
    RENDERING_METHODS,
    Renderer,
    RenderingMethod,
    Rig,
    ray_weights,
    rendering_method,
    traverse,
)
from torchstereo.render.renderer import absorption_weights, unit_weights
from torchstereo.testing import render_reference

# (backend, interpolation) pairs; k = 1 sample per voxel unless a test says otherwise.
CONFIGS = [
    ("plan", "exact"),
    ("plan", "nearest"),
    ("plan", "trilinear"),
    ("grid_sample", "nearest"),
    ("grid_sample", "trilinear"),
]
CONFIG_IDS = [f"{b}-{i}" for b, i in CONFIGS]

# Renderer keyword sets covering every method (absorption with α = 1, α < 1, normalised).
METHOD_KWARGS = [
    dict(method="mip"),
    dict(method="minip"),
    dict(method="sum"),
    dict(method="absorption", alpha=1.0),
    dict(method="absorption", alpha=0.3),
    dict(method="absorption", alpha=0.3, normalize=True),
    dict(method="slice"),
    dict(method="volume"),
]
METHOD_IDS = ["mip", "minip", "sum", "abs1", "abs.3", "abs.3n", "slice", "volume"]
LINEAR_KWARGS = [kw for kw in METHOD_KWARGS if kw["method"] in LINEAR_METHODS]
LINEAR_IDS = [
    i for i, kw in zip(METHOD_IDS, METHOD_KWARGS, strict=True) if kw["method"] in LINEAR_METHODS
]

RIGS = {
    "rows": dict(beta=30.0),
    "axis110": dict(beta=30.0, axis=(1, 1, 0)),
    "perspective": dict(beta=20.0, projection="perspective"),
    "ratio1.5": dict(beta=30.0, pixel_ratio=1.5),
    "ratio0.6": dict(beta=24.0, pixel_ratio=0.6),
}


def volumes(shape, seed, batch=3, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, *shape, generator=g, dtype=dtype)


def renderer(rig, config, **kwargs):
    backend, interpolation = config
    return Renderer(rig=rig, backend=backend, interpolation=interpolation, **kwargs)


def assert_same(a, b, method, config=("plan", "exact")):
    """MIP/MinIP/slices pick voxel values and must match exactly; sums match to rounding, and
    so does trilinear interpolation (its weights f and 1 − f round differently in mirrored or
    permuted positions, and grid_sample's normalised grid 2p/W rounds in float32)."""
    if method in ("mip", "minip", "slice", "volume") and config[1] != "trilinear":
        assert torch.equal(a, b)
    else:
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


# --------------------------------------------------------------------------- β = 0 identities
@pytest.mark.parametrize("config", CONFIGS, ids=CONFIG_IDS)
@pytest.mark.parametrize("kwargs", METHOD_KWARGS, ids=METHOD_IDS)
def test_beta_zero_is_the_volume_seen_along_z(config, kwargs):
    shape = (6, 5, 7)
    v = volumes(shape, seed=1)
    out = renderer(Rig(size=shape, beta=0.0), config, **kwargs)(v)
    method = kwargs["method"]
    if method == "volume":
        assert out.shape == (3, 2 * shape[0], 5, 7)
        assert torch.equal(out[:, : shape[0]], out[:, shape[0] :])
        assert_same(out[:, : shape[0]], v, method, config)
        return
    assert out.shape == (3, 2, 5, 7)
    assert torch.equal(out[:, 0], out[:, 1])  # β = 0: left equals right exactly
    alpha = kwargs.get("alpha", 1.0)
    expected = {
        "mip": v.amax(dim=1),
        "minip": v.amin(dim=1),
        "sum": v.sum(dim=1),
        "slice": v[:, shape[0] // 2],
    }.get(method)
    if method == "absorption":
        k = torch.arange(shape[0], dtype=torch.float64)
        w = alpha * (1 - alpha) ** k  # order 0 is the slice nearest the camera, z = D − 1
        if kwargs.get("normalize"):
            w = w / w.sum()
        expected = torch.einsum("bkhw,k->bhw", v.flip(1).double(), w).float()
        if alpha == 1.0:
            assert_same(out[:, 0], v[:, -1], "slice", config)  # α = 1 shows the front slice
    assert_same(out[:, 0], expected, method, config)


def test_slice_index_and_single_camera_ideal2d():
    shape = (7, 4, 5)
    v = volumes(shape, seed=2)
    for config in CONFIGS:
        out = renderer(Rig(size=shape, n_cameras=1), config, method="slice")(v)
        assert torch.equal(out[:, 0], v[:, 3])
        out = renderer(Rig(size=shape), config, method="slice", slice_index=5)(v)
        assert torch.equal(out, v[:, 5:6].expand(-1, 2, -1, -1))


def test_three_cameras_middle_view_is_unrotated():
    shape = (6, 5, 7)
    v = volumes(shape, seed=3)
    three = Renderer(rig=Rig(size=shape, n_cameras=3, beta=30.0))(v)
    stereo = Renderer(rig=Rig(size=shape, beta=30.0))(v)
    flat = Renderer(rig=Rig(size=shape, n_cameras=1))(v)
    assert torch.equal(three[:, 1], flat[:, 0])
    assert torch.equal(three[:, [0, 2]], stereo)


# --------------------------------------------------------------------------- geometry
def _lit(rig, config, voxel):
    shape = rig.volume_shape
    v = -torch.ones(1, *shape)
    v[(0, *voxel)] = 1.0
    k = 1 if config[1] == "exact" else 4
    return renderer(rig, config, method="mip", samples_per_voxel=k)(v)[0] == 1.0


@pytest.mark.parametrize(
    "config",
    [CONFIGS[0], CONFIGS[1], CONFIGS[3]],
    ids=[CONFIG_IDS[0], CONFIG_IDS[1], CONFIG_IDS[3]],
)
def test_single_bright_voxel_lands_where_the_rotation_predicts(config):
    shape = (12, 10, 14)
    d, h, w = shape
    rig = Rig(size=shape, beta=30.0)
    g = torch.Generator().manual_seed(4)
    for _ in range(6):
        k, j, i = (int(torch.randint(0, n, (1,), generator=g)) for n in shape)
        lit = _lit(rig, config, (k, j, i))
        centre = torch.tensor(
            [i + 0.5 - w / 2, j + 0.5 - h / 2, k + 0.5 - d / 2], dtype=torch.float64
        )
        for c in range(2):
            rot = rig.rotations[c]
            q = rot.T @ centre  # camera-frame centre
            col = math.floor(float(q[0]) + w / 2)
            # The ray nearest the centre (|u − q_x| ≤ 1/2) cuts a chord ≥ 0.45 through the unit
            # square turned by 15°, so the traversal and 4 samples per voxel both find it.
            assert bool(lit[c, j, col]), (c, (k, j, i))
            # Every lit pixel lies in that row, within the voxel's projected half-width.
            half = 0.5 * float(rot[:, 0].abs().sum())
            rows, cols = torch.nonzero(lit[c], as_tuple=True)
            assert (rows == j).all()
            u = cols.double() + 0.5 - w / 2
            assert ((u - q[0]).abs() <= half + 1e-9).all()


@pytest.mark.parametrize("config", [CONFIGS[0], CONFIGS[3]], ids=[CONFIG_IDS[0], CONFIG_IDS[3]])
def test_perspective_voxel_appears_magnified_as_eq12_predicts(config):
    shape = (32, 32, 32)
    rig = Rig(size=shape, projection="perspective", n_cameras=1)
    dist = rig.distance
    u = torch.arange(32, dtype=torch.float64) + 0.5 - 16
    for k, x_index in [(31, 26), (0, 26), (31, 5)]:  # front and back slices, both sides
        lit = _lit(rig, config, (k, 16, x_index))[0, 16]
        x, z = x_index + 0.5 - 16, k + 0.5 - 16
        centre = x * dist / (dist - z)  # pinhole projection onto the plane through the centre
        assert bool(lit[math.floor(centre + 16)])
        assert math.floor(centre + 16) != x_index  # not where the orthographic camera sees it
        # The rays that hit the voxel box are those inside its projected interval.
        corners = torch.tensor(
            [(x + a) * dist / (dist - (z + b)) for a in (-0.5, 0.5) for b in (-0.5, 0.5)]
        )
        inside = (u > corners.min()) & (u < corners.max())
        if config[1] == "exact":
            assert torch.equal(lit, inside)
        else:
            assert not (lit & ~inside).any()


@pytest.mark.parametrize("config", CONFIGS, ids=CONFIG_IDS)
@pytest.mark.parametrize("kwargs", METHOD_KWARGS, ids=METHOD_IDS)
def test_mirror_symmetry_of_the_stereo_pair(config, kwargs):
    # Right view of g = x-flip of the left view of the x-flipped g.
    shape = (8, 5, 9)
    v = volumes(shape, seed=5)
    r = renderer(Rig(size=shape, beta=30.0), config, **kwargs)
    out, flipped = r(v), r(v.flip(-1))
    views = out.shape[1] // 2
    assert_same(out[:, views:], flipped[:, :views].flip(-1), kwargs["method"], config)


@pytest.mark.parametrize("config", CONFIGS, ids=CONFIG_IDS)
@pytest.mark.parametrize("kwargs", METHOD_KWARGS, ids=METHOD_IDS)
def test_quarter_turn_is_a_permutation_of_the_volume_axes(config, kwargs):
    shape = (8, 5, 8)
    v = volumes(shape, seed=6)
    out = renderer(Rig(size=shape, beta=180.0), config, **kwargs)(v)  # cameras at ±90°
    flat = renderer(Rig(size=(8, 5, 8), n_cameras=1), config, **kwargs)
    # +90°: camera z is world x, column i is z = D − 1 − i;  −90°: camera z is −x, column i is z.
    left = flat(v.flip(1).permute(0, 3, 2, 1).contiguous())
    right = flat(v.flip(3).permute(0, 3, 2, 1).contiguous())
    views = out.shape[1] // 2
    assert_same(out[:, :views], left, kwargs["method"], config)
    assert_same(out[:, views:], right, kwargs["method"], config)


def _square_chord(u, half, theta_deg):
    """Chord of the line at offset u through a square of half-side ``half`` at angle θ."""
    c, s = math.cos(math.radians(abs(theta_deg))), math.sin(math.radians(abs(theta_deg)))
    u = u.abs()
    plateau = torch.full_like(u, 2 * half / c)
    slope = (half * (c + s) - u) / (s * c)
    return torch.where(u <= half * (c - s), plateau, torch.where(u < half * (c + s), slope, 0.0))


@pytest.mark.parametrize("config", CONFIGS, ids=CONFIG_IDS)
def test_uniform_cube_gives_chord_lengths(config):
    shape = (16, 3, 16)
    ones = torch.ones(1, *shape)
    rig = Rig(size=shape, beta=30.0)
    u, _ = rig.pixel_coordinates()
    chord = torch.stack([_square_chord(u[0], 8.0, 15.0), _square_chord(u[0], 8.0, -15.0)])
    k = 1 if config[1] == "exact" else 4
    # Sampled sums count samples inside: n/k with n within one of chord·k, so |error| ≤ 1/k.
    tol = 1e-5 if config[1] == "exact" else 1.0 / k + 1e-5
    line = renderer(rig, config, method="sum", samples_per_voxel=k)(ones)[0]
    assert ((line - chord[:, None, :]).abs() <= tol).all()
    # α → 0: exact C/α counts the voxels hit; sampled C/α is the sampled line sum.
    alpha = 1e-6
    absorb = renderer(rig, config, method="absorption", alpha=alpha, samples_per_voxel=k)(ones)[0]
    if config[1] == "exact":
        origins, directions = rig.rays()
        _, _, count = traverse(origins.reshape(-1, 3), directions.reshape(-1, 3), shape)
        target = count.view(2, 3, 16).float()
    else:
        target = line
    torch.testing.assert_close(absorb / alpha, target, rtol=1e-4, atol=1e-4)
    normalized = renderer(
        rig, config, method="absorption", alpha=0.2, normalize=True, samples_per_voxel=k
    )(ones)[0]
    torch.testing.assert_close(normalized, torch.ones_like(normalized), rtol=0, atol=1e-6)


def test_normalized_absorption_tends_to_the_mean_along_the_ray():
    shape = (9, 4, 9)
    v = volumes(shape, seed=7, batch=1, dtype=torch.float64)
    rig = Rig(size=shape, beta=40.0)
    out = Renderer(rig=rig, method="absorption", alpha=1e-7, normalize=True)(v)[0]
    origins, directions = rig.rays()
    index, _, count = traverse(origins.reshape(-1, 3), directions.reshape(-1, 3), shape)
    values = v.reshape(-1)[index.clamp_min(0)] * (index >= 0)
    mean = (values.sum(dim=1) / count).view(2, 4, 9)
    torch.testing.assert_close(out, mean, rtol=0, atol=1e-5)


def test_pixels_missing_the_cube_get_the_background():
    # A thin slab turned by 90°: columns beyond its depth see nothing.
    shape = (4, 3, 12)
    v = -1.0 - torch.rand(2, *shape, generator=torch.Generator().manual_seed(8))
    for config in CONFIGS:
        out = renderer(Rig(size=shape, beta=180.0), config, method="mip")(v)
        assert torch.equal(out[..., :4], torch.zeros_like(out[..., :4]))
        assert torch.equal(out[..., 8:], torch.zeros_like(out[..., 8:]))
        assert (out[..., 4:8] <= -1.0).all()


def test_minip_is_not_biased_by_outside_samples():
    shape = (8, 4, 8)
    v = 1.0 + torch.rand(2, *shape, generator=torch.Generator().manual_seed(9))
    for config in CONFIGS:
        out = renderer(Rig(size=shape, beta=50.0), config, method="minip")(v)
        hit = out != 0
        assert hit.float().mean() > 0.8
        assert (out[hit] >= 1.0).all()


# --------------------------------------------------------------------------- cross-checks
@pytest.mark.parametrize("rig_name", list(RIGS))
@pytest.mark.parametrize("kwargs", METHOD_KWARGS, ids=METHOD_IDS)
def test_exact_plan_equals_the_per_pixel_reference(rig_name, kwargs):
    shape = (5, 4, 6)
    rig = Rig(size=shape, **RIGS[rig_name])
    v = volumes(shape, seed=10, batch=2, dtype=torch.float64)
    out = Renderer(rig=rig, **kwargs)(v)
    for b in range(2):
        ref = render_reference(v[b], rig, **kwargs)
        torch.testing.assert_close(out[b], ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("rig_name", list(RIGS))
@pytest.mark.parametrize("interpolation, k", [("nearest", 1), ("trilinear", 1), ("trilinear", 3)])
@pytest.mark.parametrize("kwargs", METHOD_KWARGS, ids=METHOD_IDS)
def test_sampled_plan_equals_grid_sample(rig_name, interpolation, k, kwargs):
    shape = (5, 4, 6)
    rig = Rig(size=shape, **RIGS[rig_name])
    v = volumes(shape, seed=11, dtype=torch.float64)
    common = dict(rig=rig, interpolation=interpolation, samples_per_voxel=k, **kwargs)
    plan = Renderer(backend="plan", **common)(v)
    grid = Renderer(backend="grid_sample", **common)(v)
    torch.testing.assert_close(plan, grid, rtol=0, atol=1e-10)


def test_backends_agree_in_float32_within_rounding():
    shape = (16, 8, 16)
    rig = Rig(size=shape, beta=30.0)
    v = volumes(shape, seed=12, batch=4)
    for method in ("mip", "sum", "absorption"):
        common = dict(rig=rig, method=method, interpolation="trilinear", alpha=0.2)
        plan = Renderer(backend="plan", samples_per_voxel=2, **common)(v)
        grid = Renderer(backend="grid_sample", samples_per_voxel=2, **common)(v)
        torch.testing.assert_close(plan, grid, rtol=1e-5, atol=1e-4)


def test_nearest_sampling_reads_a_subset_of_the_exact_traversal():
    shape = (12, 4, 12)
    rig = Rig(size=shape, beta=30.0)
    v = volumes(shape, seed=13, batch=4, dtype=torch.float64)
    exact = {m: Renderer(rig=rig, method=m)(v) for m in ("mip", "minip", "sum")}
    origins, directions = rig.rays()
    _, _, count = traverse(origins.reshape(-1, 3), directions.reshape(-1, 3), shape)
    count = count.view(1, 2, 4, 12).double()
    for k in (1, 2, 8):
        for backend in ("plan", "grid_sample"):
            common = dict(rig=rig, backend=backend, interpolation="nearest", samples_per_voxel=k)
            assert (Renderer(method="mip", **common)(v) <= exact["mip"]).all()
            assert (Renderer(method="minip", **common)(v) >= exact["minip"]).all()
            # Riemann sum of a piecewise-constant integrand: only the 1/k-intervals that
            # straddle a voxel face or a segment end can be wrong, each by ≤ 2·max|g|/k.
            line = Renderer(method="sum", **common)(v)
            bound = 2 * v.abs().amax() * (count + 1) / k
            assert ((line - exact["sum"]).abs() <= bound).all()


@pytest.mark.parametrize("rig_name", list(RIGS))
@pytest.mark.parametrize("config", CONFIGS, ids=CONFIG_IDS)
@pytest.mark.parametrize("kwargs", LINEAR_KWARGS, ids=LINEAR_IDS)
def test_matrix_reproduces_each_linear_renderer(rig_name, config, kwargs):
    shape = (5, 4, 6)
    rig = Rig(size=shape, **RIGS[rig_name])
    r = renderer(rig, config, **kwargs)
    a = r.matrix()
    views, hp, wp = r.output_shape(shape)
    assert a.is_sparse and a.dtype == torch.float64
    assert a.shape == (views * hp * wp, 5 * 4 * 6)
    v = volumes(shape, seed=14, dtype=torch.float64)
    out = r(v)
    torch.testing.assert_close((a @ v.flatten(1).T).T, out.flatten(1), rtol=0, atol=1e-10)


@pytest.mark.parametrize("rig_name", ["rows", "axis110", "ratio1.5"])
@pytest.mark.parametrize("config", CONFIGS, ids=CONFIG_IDS)
@pytest.mark.parametrize("kwargs", LINEAR_KWARGS, ids=LINEAR_IDS)
def test_adjointness(rig_name, config, kwargs):
    # ⟨S g, y⟩ = ⟨g, Sᵀ y⟩ with the fast forward path and the transposed matrix.
    shape = (5, 4, 6)
    r = renderer(Rig(size=shape, **RIGS[rig_name]), config, **kwargs)
    g = volumes(shape, seed=17, batch=2, dtype=torch.float64)
    y = torch.randn(2, *r.output_shape(shape), generator=torch.Generator().manual_seed(18))
    y = y.double()
    lhs = (r(g) * y).sum(dim=(1, 2, 3))
    rhs = (g * r.adjoint(y)).sum(dim=(1, 2, 3))
    torch.testing.assert_close(lhs, rhs, rtol=1e-12, atol=1e-10)


def test_matrix_pushes_white_noise_covariance_through_s():
    # K = I for white noise: Var(pixel) = Σ_j A_ij², which is also the empirical variance.
    shape = (6, 3, 6)
    r = Renderer(rig=Rig(size=shape, beta=30.0), method="absorption", alpha=0.4)
    a = r.matrix().to_dense()
    predicted = (a @ a.T).diagonal()
    n = 4000
    out = r(volumes(shape, seed=15, batch=n, dtype=torch.float64)).flatten(1)
    empirical = out.var(dim=0)
    # The sample variance of a Gaussian has standard error σ²·sqrt(2/(n − 1)); allow 4 of them.
    tolerance = 4 * predicted * math.sqrt(2 / (n - 1))
    assert ((empirical - predicted).abs() <= tolerance).all()


# --------------------------------------------------------------------------- engineering
def test_results_do_not_depend_on_batch_chunking():
    shape = (8, 6, 8)
    v = volumes(shape, seed=16, batch=7)
    for config in CONFIGS:
        for method in ("mip", "absorption"):
            whole = renderer(Rig(size=shape, beta=30.0), config, method=method, alpha=0.5)
            one = renderer(
                Rig(size=shape, beta=30.0), config, method=method, alpha=0.5, chunk_bytes=1
            )
            assert torch.equal(whole(v), one(v))
            assert torch.equal(whole(v[3:4]), whole(v)[3:4])


def test_integer_input_and_output_shape():
    shape = (4, 3, 5)
    r = Renderer(rig=Rig(size=shape, beta=10.0, pixel_ratio=2.0), method="volume")
    out = r(torch.ones(2, *shape, dtype=torch.int64))
    assert out.dtype == torch.float32
    assert out.shape == (2, *r.output_shape(shape)) == (2, 8, 6, 10)
    assert r.is_linear and not Renderer(rig=Rig(size=shape)).is_linear


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(method="xray"), "method"),
        (dict(backend="opengl"), "backend"),
        (dict(interpolation="cubic"), "interpolation"),
        (dict(backend="grid_sample", interpolation="exact"), "exact"),
        (dict(method="absorption", alpha=0.0), "alpha"),
        (dict(method="absorption", alpha=1.5), "alpha"),
        (dict(method="absorption", alpha=float("nan")), "alpha"),
        (dict(samples_per_voxel=0), "samples_per_voxel"),
        (dict(samples_per_voxel=1.5), "samples_per_voxel"),
        (dict(method="slice", slice_index=4), "slice_index"),
        (dict(method="slice", slice_index=-1), "slice_index"),
        (dict(method="mip", slice_index=1), "slice_index"),
        (dict(method="mip", normalize=True), "normalize"),
        (dict(chunk_bytes=0), "chunk_bytes"),
    ],
)
def test_bad_renderer_arguments_raise_naming_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Renderer(rig=Rig(size=(4, 3, 5)), **kwargs)


def test_bad_calls_raise():
    r = Renderer(rig=Rig(size=(4, 3, 5)))
    with pytest.raises(ValueError, match="rig"):
        Renderer(rig=(4, 3, 5))
    with pytest.raises(ValueError, match="shape"):
        r(torch.zeros(4, 3, 5))  # missing batch dimension
    with pytest.raises(ValueError, match="shape"):
        r(torch.zeros(2, 4, 3, 6))
    with pytest.raises(ValueError, match="Tensor"):
        r([[0.0]])
    with pytest.raises(ValueError, match="not linear"):
        r.matrix()
    with pytest.raises(ValueError, match="images"):
        Renderer(rig=Rig(size=(4, 3, 5)), method="sum").adjoint(torch.zeros(1, 1, 3, 5))
    with pytest.raises(ValueError, match="volume_shape"):
        r.output_shape((4, 3, 6))


# --------------------------------------------------------------------------- declarations
# (cameras, β): one camera sits at θ = 0; -0.0 is β = 0 too, 1e-9 is not.
CAMERAS_BETA = [(1, 0.0)] + [(c, b) for c in (2, 3) for b in (0.0, -0.0, 1e-9, 30.0)]


@pytest.mark.parametrize("n_cameras, beta", CAMERAS_BETA)
@pytest.mark.parametrize("kwargs", METHOD_KWARGS, ids=METHOD_IDS)
def test_declared_view_properties_for_every_method_and_beta(kwargs, n_cameras, beta):
    shape = (4, 3, 5)
    method = kwargs["method"]
    for backend, interpolation in CONFIGS:
        r = Renderer(
            rig=Rig(size=shape, n_cameras=n_cameras, beta=beta),
            backend=backend,
            interpolation=interpolation,
            **kwargs,
        )
        reads_slices = method in ("slice", "volume")
        assert r.views_identical == (n_cameras >= 2 and beta == 0.0 and not reads_slices)
        assert r.selects_voxels == (reads_slices and interpolation != "trilinear")
        assert r.views_are_slices == (method == "volume")
        assert r.is_linear == (method in LINEAR_METHODS)
        if r.views_identical:  # declared identical: they are, pixel for pixel
            out = r(volumes(shape, seed=11, batch=2))
            assert all(torch.equal(out[:, 0], out[:, k]) for k in range(n_cameras))


@pytest.mark.parametrize("rig_name", ["rows", "axis110", "ratio0.6"])
@pytest.mark.parametrize("method", ["slice", "volume"])
def test_selected_voxels_have_weight_one(rig_name, method):
    """selects_voxels: every row of A holds at most one weight, and it is 1; trilinear
    points mix several voxels and are not declared."""
    shape = (5, 4, 6)
    rig = Rig(size=shape, **RIGS[rig_name])
    for backend, interpolation in CONFIGS:
        r = Renderer(rig=rig, method=method, backend=backend, interpolation=interpolation)
        a = r.matrix().coalesce()
        per_row = torch.bincount(a.indices()[0], minlength=a.shape[0])
        if r.selects_voxels:
            assert int(per_row.max()) == 1 and torch.equal(a.values(), torch.ones_like(a.values()))
        else:
            assert interpolation == "trilinear" and int(per_row.max()) > 1


def test_every_method_is_one_entry_of_the_table():
    assert METHODS == tuple(RENDERING_METHODS)
    assert METHODS == ("mip", "minip", "sum", "absorption", "slice", "volume")
    for name, entry in RENDERING_METHODS.items():
        assert rendering_method(name) is entry and entry.name == name
        assert entry.is_linear == (entry.weights is not None) == (entry.extremum is None)
        assert entry.is_linear == (name in LINEAR_METHODS)
    assert RENDERING_METHODS["mip"].extremum is MAXIMUM
    assert RENDERING_METHODS["minip"].extremum is MINIMUM
    with pytest.raises(ValueError, match="exactly one of extremum and weights"):
        RenderingMethod("both", extremum=MAXIMUM, weights=unit_weights)
    with pytest.raises(ValueError, match="exactly one of extremum and weights"):
        RenderingMethod("neither")


def test_unknown_method_raises_naming_the_allowed_values():
    allowed = "method must be one of ('mip', 'minip', 'sum', 'absorption', 'slice', 'volume')"
    for call in (
        lambda: Renderer(rig=Rig(size=(4, 3, 5)), method="xray"),
        lambda: render_reference(torch.zeros(4, 3, 5), Rig(size=(4, 3, 5)), method="xray"),
        lambda: rendering_method("xray"),
    ):
        with pytest.raises(ValueError, match=re.escape(allowed + ", got 'xray'")):
            call()
    with pytest.raises(ValueError, match="not linear"):
        valid, order, length = torch.ones(1, 2, dtype=torch.bool), torch.arange(2)[None], None
        ray_weights("mip", valid, order, length, opacity=1.0)


def test_a_new_method_is_one_table_entry(monkeypatch):
    """A linear method (the first voxel hit) and a non-linear one (MIP again), each added as
    one entry, render on every backend and agree with the reference renderer."""
    first_hit = RenderingMethod(
        "first_hit",
        weights=lambda valid, order, length, opacity, normalize: (valid & (order == 0)).double(),
    )
    monkeypatch.setitem(RENDERING_METHODS, "first_hit", first_hit)
    monkeypatch.setitem(RENDERING_METHODS, "brightest", RenderingMethod("brightest", MAXIMUM))
    shape = (5, 4, 6)
    rig = Rig(size=shape, beta=30.0)
    v = volumes(shape, seed=12, batch=2, dtype=torch.float64)
    new = Renderer(rig=rig, method="first_hit")
    assert new.is_linear and not new.views_identical and not new.selects_voxels
    # the front voxel: absorption with α = 1 has the same weights
    assert torch.equal(new(v), Renderer(rig=rig, method="absorption", alpha=1.0)(v))
    assert torch.equal(Renderer(rig=rig, method="brightest")(v), Renderer(rig=rig)(v))
    for method in ("first_hit", "brightest"):
        reference = render_reference(v[0], rig, method=method)
        torch.testing.assert_close(Renderer(rig=rig, method=method)(v)[0], reference)
        nearest = dict(rig=rig, method=method, interpolation="nearest")
        grid = Renderer(backend="grid_sample", **nearest)(v)
        torch.testing.assert_close(grid, Renderer(**nearest)(v))


@pytest.mark.parametrize("alpha", [1.0, 0.3, 1e-3])
@pytest.mark.parametrize("normalize", [False, True])
def test_absorption_weights_are_the_front_to_back_recursion(alpha, normalize):
    """Eq. (15)–(16) read literally: C += τ·a·c, τ *= 1 − a from the camera, over 0; with
    normalize divided by the accumulated opacity 1 − τ."""
    values = torch.randn(4, 7, generator=torch.Generator().manual_seed(13), dtype=torch.float64)
    hits = torch.tensor([7, 3, 1, 0])
    order = torch.arange(7).expand(4, 7)
    valid = order < hits[:, None]
    weights = absorption_weights(
        valid, order, torch.ones(4, 7, dtype=torch.float64), alpha, normalize
    )
    for ray in range(4):
        color, transmittance = 0.0, 1.0
        for v in values[ray, : hits[ray]].tolist():
            color += transmittance * alpha * v
            transmittance *= 1.0 - alpha
        if normalize and hits[ray] > 0:
            color /= 1.0 - transmittance
        got = float((weights[ray] * values[ray]).sum())
        assert got == pytest.approx(color, rel=1e-12, abs=1e-15)


def test_the_renderer_takes_numpy_volumes_as_tensors():
    import numpy as np

    from torchstereo.render import Renderer, Rig

    volumes = np.random.default_rng(0).normal(size=(2, 8, 8, 8)).astype(np.float32)
    renderer = Renderer(rig=Rig(n_cameras=2, beta=20.0, size=8), method="mip")
    assert torch.equal(renderer(volumes), renderer(torch.from_numpy(volumes.copy())))


@pytest.mark.parametrize("rig_name", list(RIGS))
@pytest.mark.parametrize("config", CONFIGS, ids=CONFIG_IDS)
@pytest.mark.parametrize("kwargs", METHOD_KWARGS, ids=METHOD_IDS)
def test_an_empty_batch_renders_to_no_images(rig_name, config, kwargs):
    r = renderer(Rig(n_cameras=3, size=(6, 7, 5), **RIGS[rig_name]), config, **kwargs)
    out = r(torch.zeros(0, 6, 7, 5))
    assert out.shape == (0, *r.output_shape((6, 7, 5)))


# ---------------------------------------------------------------------------- building on first use


@pytest.fixture
def setup_calls(monkeypatch):
    """Counts the builds of every renderer: the calls that make its kernel."""
    calls = []
    original = _kernels.make_kernel

    def counted(spec, ray_plan):
        calls.append(ray_plan.__self__)  # the renderer whose plan it is
        return original(spec, ray_plan)

    monkeypatch.setattr(_kernels, "make_kernel", counted)
    return calls


FIRST_USES = {
    "forward": lambda r: r(torch.zeros(2, *r.rig.volume_shape)),
    "to": lambda r: r.to("cpu"),
    "buffers": lambda r: list(r.buffers()),
    "path": lambda r: r.path,
    "table": lambda r: r.table,
}


@pytest.mark.parametrize("use", FIRST_USES, ids=list(FIRST_USES))
@pytest.mark.parametrize("backend", ["plan", "grid_sample"])
def test_construction_builds_nothing_and_the_first_use_builds_once(setup_calls, use, backend):
    renderer = Renderer(rig=Rig(n_cameras=2, beta=20.0, size=6), backend=backend)
    assert setup_calls == []
    FIRST_USES[use](renderer)
    assert setup_calls == [renderer]
    for again in FIRST_USES.values():
        again(renderer)
    assert setup_calls == [renderer]


def test_moving_an_unbuilt_renderer_moves_its_plan():
    renderer = Renderer(rig=Rig(n_cameras=2, beta=20.0, size=6)).to("meta")
    assert renderer.table.index.device.type == "meta"
    assert {b.device.type for b in renderer.buffers()} == {"meta"}


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(method="mip"),
        dict(method="mip", mip_taps="slabs"),
        dict(method="mip", interpolation="trilinear", samples_per_voxel=2),
        dict(method="absorption", alpha=0.5),
        dict(method="volume"),
        dict(method="slice"),
        dict(method="mip", backend="grid_sample"),
        dict(method="sum", backend="grid_sample"),
    ],
)
@pytest.mark.parametrize("rig_kwargs", [{}, dict(projection="perspective"), dict(axis=(1, 1, 0))])
def test_moving_an_unbuilt_renderer_moves_everything_its_build_makes(kwargs, rig_kwargs):
    rig = Rig(n_cameras=2, beta=20.0, size=6, **rig_kwargs)
    renderer = Renderer(rig=rig, **kwargs).to("meta")
    assert {b.device.type for b in renderer.buffers()} == {"meta"}
    images = renderer(torch.zeros(3, *rig.volume_shape, device="meta"))
    assert images.device.type == "meta"
    assert images.shape == (3, *renderer.output_shape(rig.volume_shape))


def test_probing_a_name_it_does_not_have_builds_nothing(setup_calls):
    renderer = Renderer(rig=Rig(n_cameras=2, beta=20.0, size=6))
    assert not hasattr(renderer, "__name__")  # what Hydra's instantiate asks of its result
    assert not hasattr(renderer, "no_such_attribute")
    assert renderer.views_identical is False and renderer.output_shape((6, 6, 6)) == (2, 6, 6)
    assert setup_calls == []


def test_threads_rendering_with_an_unbuilt_renderer_build_it_once(setup_calls):
    import threading

    renderer = Renderer(rig=Rig(n_cameras=2, beta=20.0, size=8, projection="perspective"))
    volumes = torch.randn(4, 8, 8, 8, generator=torch.Generator().manual_seed(0))
    start, images = threading.Barrier(4), [None] * 4

    def render(i: int) -> None:
        start.wait()
        images[i] = renderer(volumes)

    threads = [threading.Thread(target=render, args=(i,)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert setup_calls == [renderer]
    assert all(torch.equal(image, images[0]) for image in images)


def test_a_build_that_fails_is_tried_again_on_the_next_use(monkeypatch):
    renderer = Renderer(rig=Rig(n_cameras=2, beta=20.0, size=6))
    original, failures = _kernels.make_kernel, []

    def fails_once(spec, ray_plan):
        if not failures:
            failures.append(1)
            raise MemoryError("no room for the plan")
        return original(spec, ray_plan)

    monkeypatch.setattr(_kernels, "make_kernel", fails_once)
    volumes = torch.randn(2, 6, 6, 6, generator=torch.Generator().manual_seed(0))
    with pytest.raises(MemoryError, match="no room"):
        renderer(volumes)
    expected = Renderer(rig=Rig(n_cameras=2, beta=20.0, size=6))(volumes)
    assert torch.equal(renderer(volumes), expected)
