"""Display operators T: identity, luminance (GSDF, LUT), quantisation, crosstalk, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.optimize import brentq

from torchstereo.display import (
    GSDF,
    Compose,
    Crosstalk,
    DisplayNoise,
    Identity,
    LuminanceLUT,
    Quantize,
    gray_mapping,
    gsdf_jnd_index,
    gsdf_luminance,
)


def _images(shape=(3, 2, 5, 4), seed=0):
    return torch.randn(shape, generator=torch.Generator().manual_seed(seed))


def _apply_matrix(op, x):
    b, v, h, w = x.shape
    m = op.matrix((v, h, w)).to_dense()
    return (x.double().reshape(b, -1) @ m.T).reshape(b, v, h, w)


# --- Identity and Compose ---------------------------------------------------------------


def test_identity_is_eq17():
    x = _images()
    assert Identity()(x) is x
    m = Identity().matrix((2, 5, 4))
    assert m.is_sparse and m.dtype == torch.float64
    assert torch.equal(m.to_dense(), torch.eye(40, dtype=torch.float64))


@pytest.mark.parametrize("bad", [torch.zeros(2, 5, 4), torch.zeros(1, 2, 5, 4, dtype=torch.int64)])
def test_bad_images_raise(bad):
    with pytest.raises(ValueError, match="images"):
        Identity()(bad)


def _linear_members(h=5, w=4):
    cmap = torch.linspace(0.0, 0.3, h * w, dtype=torch.float64).reshape(h, w)
    return [
        Identity(),
        Crosstalk(left_to_right=0.05),
        Crosstalk(left_to_right=0.02, right_to_left=0.1),
        Crosstalk(left_to_right=cmap, right_to_left=cmap.flip(0)),
        Compose([Crosstalk(left_to_right=0.1), Crosstalk(left_to_right=0.2, right_to_left=0.0)]),
        Compose([]),
    ]


@pytest.mark.parametrize("views", [2, 3])
@pytest.mark.parametrize("k", range(6))
def test_matrix_reproduces_linear_members(k, views):
    op = _linear_members()[k]
    assert op.is_linear
    x = _images((3, views, 5, 4), seed=k)
    torch.testing.assert_close(op(x).double(), _apply_matrix(op, x), rtol=1e-6, atol=1e-6)


def test_compose_matrix_is_product_and_order():
    a, b = Crosstalk(left_to_right=0.1), Crosstalk(left_to_right=0.3, right_to_left=0.05)
    m = Compose([a, b]).matrix((2, 3, 3)).to_dense()
    torch.testing.assert_close(m, b.matrix((2, 3, 3)).to_dense() @ a.matrix((2, 3, 3)).to_dense())
    q, g = Quantize(bits=8), GSDF()
    x = _images()
    assert torch.equal(Compose([q, g])(x), g(q(x)))
    assert not torch.equal(Compose([g, q])(x), g(q(x)))
    with pytest.raises(ValueError, match=r"ops\[0\] \(Quantize\) is not linear"):
        Compose([q, g]).matrix((2, 5, 4))


def test_compose_checks_members():
    with pytest.raises(ValueError, match=r"ops\[1\] must be a DisplayOperator"):
        Compose([Identity(), torch.nn.Identity()])
    with pytest.raises(ValueError, match="same key"):
        Compose([DisplayNoise(std=1.0), DisplayNoise(std=2.0)])
    Compose([DisplayNoise(std=1.0), DisplayNoise(std=2.0, key=1)])


# --- Crosstalk ---------------------------------------------------------------------------


def test_crosstalk_mixes_as_formula():
    x = _images((4, 3, 6, 5))
    c_lr, c_rl = 0.03, 0.11
    y = Crosstalk(left_to_right=c_lr, right_to_left=c_rl)(x)
    torch.testing.assert_close(y[:, 0], (1 - c_rl) * x[:, 0] + c_rl * x[:, 1])
    torch.testing.assert_close(y[:, 1], (1 - c_lr) * x[:, 1] + c_lr * x[:, 0])
    assert torch.equal(y[:, 2], x[:, 2])  # views beyond the pair pass unchanged
    sym = Crosstalk(left_to_right=0.2)(x)
    torch.testing.assert_close(sym[:, 0], 0.8 * x[:, 0] + 0.2 * x[:, 1])
    torch.testing.assert_close(sym[:, 1], 0.8 * x[:, 1] + 0.2 * x[:, 0])
    # total luminance of a pair is preserved by symmetric leakage
    torch.testing.assert_close(sym[:, :2].sum(1), x[:, :2].sum(1))


def test_crosstalk_maps_from_files(tmp_path):
    h, w = 4, 6
    rng = np.random.default_rng(3)
    lr, rl = rng.uniform(0, 0.2, (h, w)), rng.uniform(0, 0.2, (h, w))
    x = _images((2, 2, h, w)).double()
    np.save(tmp_path / "both.npy", np.stack([lr, rl]))
    y = Crosstalk(map_path=tmp_path / "both.npy")(x)
    torch.testing.assert_close(
        y[:, 0], (1 - torch.from_numpy(rl)) * x[:, 0] + torch.from_numpy(rl) * x[:, 1]
    )
    torch.testing.assert_close(
        y[:, 1], (1 - torch.from_numpy(lr)) * x[:, 1] + torch.from_numpy(lr) * x[:, 0]
    )
    np.savetxt(tmp_path / "one.csv", lr, delimiter=",")
    np.save(tmp_path / "one.npy", lr)
    for name in ("one.csv", "one.npy"):
        z = Crosstalk(map_path=tmp_path / name)(x)
        c = torch.from_numpy(lr)
        torch.testing.assert_close(z[:, 0], (1 - c) * x[:, 0] + c * x[:, 1])
    with pytest.raises(ValueError, match="are 5×6"):
        Crosstalk(map_path=tmp_path / "one.npy")(torch.zeros(1, 2, 5, 6))
    with pytest.raises(ValueError, match="not both"):
        Crosstalk(map_path=tmp_path / "one.npy", right_to_left=0.1)
    np.save(tmp_path / "bad.npy", np.zeros((3, h, w)))
    with pytest.raises(ValueError, match=r"\[2, H, W\]"):
        Crosstalk(map_path=tmp_path / "bad.npy")
    np.save(tmp_path / "big.npy", np.full((h, w), 1.5))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        Crosstalk(map_path=tmp_path / "big.npy")


def test_crosstalk_checks():
    with pytest.raises(ValueError, match="at least 2 views"):
        Crosstalk()(torch.zeros(1, 1, 3, 3))
    with pytest.raises(ValueError, match="at least 2 views"):
        Crosstalk().matrix((1, 3, 3))
    with pytest.raises(ValueError, match="left_to_right"):
        Crosstalk(left_to_right=-0.1)
    with pytest.raises(ValueError, match="right_to_left"):
        Crosstalk(right_to_left=2.0)


# --- Quantize ----------------------------------------------------------------------------


@pytest.mark.parametrize("bits, offset, scale", [(8, 128, 32), (10, 512, 128)])
def test_quantize_levels(bits, offset, scale):
    q = Quantize(bits=bits)
    assert gray_mapping(bits) == (offset, scale, 2**bits - 1)
    lo, hi = -offset / scale, (2**bits - 1 - offset) / scale
    ramp = torch.linspace(lo - 1, hi + 1, 20001, dtype=torch.float64).view(1, 1, 1, -1)
    levels = q.levels(ramp)
    assert levels.min() == 0 and levels.max() == 2**bits - 1
    assert torch.unique(levels).numel() == 2**bits  # every level is reached
    out = q(ramp)
    torch.testing.assert_close(out, (levels.double() - offset) / scale)
    inside = (ramp >= lo) & (ramp <= hi)
    assert float((out - ramp)[inside].abs().max()) <= 0.5 / scale + 1e-12
    assert float(out.min()) == lo and float(out.max()) == hi  # saturation


def test_quantize_rounding_and_nonlinearity():
    x = torch.tensor([0.5, 1.5, 2.0, 2.9]).view(1, 1, 1, 4) / 32  # G = 128.5, 129.5, 130, 130.9
    assert Quantize().levels(x).flatten().tolist() == [129, 130, 130, 131]
    assert Quantize(rounding="truncate").levels(x).flatten().tolist() == [128, 129, 130, 130]
    q = Quantize()
    assert not q.is_linear
    with pytest.raises(ValueError, match="not linear"):
        q.matrix((2, 3, 3))
    a, b = torch.full((1, 1, 1, 1), 0.01), torch.full((1, 1, 1, 1), 0.01)
    assert q(a + b).item() != (q(a) + q(b)).item()  # 0.02 → 1/32, but 0.01 → 0
    for kwargs, name in [
        ({"bits": 0}, "bits"),
        ({"bits": 8, "gray_scale": 0}, "gray_scale"),
        ({"gray_offset": 300}, "gray_offset"),
        ({"rounding": "up"}, "rounding"),
    ]:
        with pytest.raises(ValueError, match=name):
            Quantize(**kwargs)


# --- GSDF and LUT ------------------------------------------------------------------------


def _exact_jnd(lum: float) -> float:
    return brentq(lambda j: float(gsdf_luminance(j)) - lum, 1.0, 1023.0, xtol=1e-13)


def test_gsdf_formula_range_and_monotone():
    j = torch.linspace(1, 1023, 100_001, dtype=torch.float64)
    lum = gsdf_luminance(j)
    assert bool((lum[1:] > lum[:-1]).all())
    assert abs(float(lum[0]) - 0.05) < 1e-4 and abs(float(lum[-1]) - 3993.4) < 0.1
    # Published inverse polynomial vs the forward formula: within 0.1 JND everywhere.
    assert float((gsdf_jnd_index(lum) - j).abs().max()) < 0.1
    # Exact (bisection) inverse: round trip to round-off, and agrees with a scipy root.
    assert float((gsdf_jnd_index(lum[::997], exact=True) - j[::997]).abs().max()) < 1e-9
    assert abs(float(gsdf_jnd_index(120.0, exact=True)) - _exact_jnd(120.0)) < 1e-9
    with pytest.raises(ValueError, match="jnd"):
        gsdf_luminance(0.5)
    with pytest.raises(ValueError, match="luminance"):
        gsdf_jnd_index(5000.0)


@pytest.mark.parametrize("bits, ambient", [(8, 0.0), (10, 2.0)])
def test_gsdf_display_has_equal_jnd_steps(bits, ambient):
    g = GSDF(l_min=0.8, l_max=450.0, ambient=ambient, bits=bits)
    n = 2**bits
    levels = torch.arange(n, dtype=torch.float64)
    lum = g.luminance_of_levels(levels)
    assert bool((lum[1:] > lum[:-1]).all())
    assert abs(float(lum[0]) - (0.8 + ambient)) < 1e-9
    assert abs(float(lum[-1]) - (450.0 + ambient)) < 1e-7
    jnd = torch.tensor([_exact_jnd(float(v)) for v in lum[:: n // 64]], dtype=torch.float64)
    steps = torch.diff(jnd) / (n // 64)
    expected = (_exact_jnd(450.0 + ambient) - _exact_jnd(0.8 + ambient)) / (n - 1)
    torch.testing.assert_close(steps, torch.full_like(steps, expected), rtol=1e-8, atol=1e-9)
    # data units → driving level d = offset + scale·x
    off, scale, _ = gray_mapping(bits)
    x = ((levels[::7] - off) / scale).view(1, 1, 1, -1)
    torch.testing.assert_close(g(x).double().flatten(), lum[::7], rtol=1e-6, atol=0)


def test_gsdf_checks():
    for kwargs, name in [
        ({"l_min": 0.0}, "l_min"),
        ({"l_max": 0.4}, "l_max"),
        ({"ambient": -1.0}, "ambient"),
        ({"l_min": 0.01}, "GSDF range"),
        ({"l_max": 3990.0, "ambient": 10.0}, "GSDF range"),
    ]:
        with pytest.raises(ValueError, match=name):
            GSDF(**kwargs)


def test_lut_reads_csv_and_interpolates(tmp_path):
    path = tmp_path / "lut.csv"
    path.write_text("# measured\ngray,luminance\n0,0.5\n100,40.5\n255,350\n")
    t = LuminanceLUT(csv_path=path)
    off, scale = 128, 32
    x = ((torch.tensor([0.0, 100.0, 255.0, 50.0, 177.5]) - off) / scale).view(1, 1, 1, -1)
    expected = [0.5, 40.5, 350.0, 20.5, 40.5 + (77.5 / 155) * (350 - 40.5)]
    torch.testing.assert_close(t(x).double().flatten(), torch.tensor(expected, dtype=torch.float64))
    assert t(torch.full((1, 1, 1, 1), 100.0)).item() == 350.0  # clipped at the last entry
    # A table of GSDF values read at integer levels reproduces GSDF ∘ Quantize.
    g = GSDF()
    table = [[d, float(g.luminance_of_levels(torch.tensor(float(d))))] for d in range(256)]
    q, y = Quantize(), _images()
    torch.testing.assert_close(LuminanceLUT(table=table)(q(y)), g(q(y)), rtol=1e-6, atol=0)


@pytest.mark.parametrize(
    "text, match",
    [
        ("0,1\n0,2\n", "strictly increasing"),
        ("0,1\n", "at least two"),
        ("0,1\nx,2\n", "not numeric"),
        ("0,1\n300,2\n", r"\[0, 255\]"),
        ("0,1\n10,-2\n", "≥ 0"),
        ("0\n1\n", "two columns"),
    ],
)
def test_lut_rejects_bad_tables(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        LuminanceLUT(csv_path=path)


def test_lut_needs_one_source(tmp_path):
    with pytest.raises(ValueError, match="exactly one"):
        LuminanceLUT()
    with pytest.raises(ValueError, match="not a file"):
        LuminanceLUT(csv_path=tmp_path / "missing.csv")


# --- DisplayNoise ------------------------------------------------------------------------


def test_noise_reproducible_per_image_index():
    t = DisplayNoise(std=0.3, relative=0.05)
    x = _images((6, 2, 8, 8))
    full = t(x, indices=range(10, 16), seed=4, stream=1)
    parts = torch.cat(
        [
            t(x[:2], indices=[10, 11], seed=4, stream=1),
            t(x[2:], indices=torch.arange(12, 16), seed=4, stream=1),
        ]
    )
    assert torch.equal(full, parts)
    perm = torch.tensor([5, 0, 3, 1, 4, 2])
    assert torch.equal(t(x[perm], indices=(perm + 10).tolist(), seed=4, stream=1), full[perm])
    for kwargs in ({"seed": 5, "stream": 1}, {"seed": 4, "stream": 0}):
        assert not torch.equal(t(x, indices=range(10, 16), **kwargs), full)
    other_key = DisplayNoise(std=0.3, relative=0.05, key=1)
    assert not torch.equal(other_key(x, indices=range(10, 16), seed=4, stream=1), full)
    assert torch.equal(t(x), t(x, indices=range(6)))  # default indices 0 … B − 1


def test_noise_seeds_use_all_64_bits():
    """Seeds s and s + 2**32 are different runs (a 32-bit seed would give them one noise)."""
    t = DisplayNoise(std=1.0)
    x = torch.zeros(3, 2, 4, 4)
    base = t(x, indices=[0, 1, 2], seed=5)
    for other in (5 + 2**32, 5 + 2**63):
        assert not torch.equal(t(x, indices=[0, 1, 2], seed=other), base)
    # one image of a big seed is the same in any batch it is drawn in
    big = 2**64 - 3
    whole = t(torch.zeros(9, 2, 4, 4), indices=range(100, 109), seed=big, stream=1)
    assert torch.equal(t(x[:1], indices=[104], seed=big, stream=1), whole[4:5])
    with pytest.raises(ValueError, match="seed"):
        t(x, seed=2**64)


@pytest.mark.parametrize("level, std, relative", [(0.0, 0.7, 0.0), (10.0, 0.5, 0.1)])
def test_noise_mean_and_variance(level, std, relative):
    n_img, shape = 8, (2, 32, 32)
    x = torch.full((n_img, *shape), level)
    noise = (DisplayNoise(std=std, relative=relative)(x, seed=11) - level).double().flatten()
    var = std**2 + (relative * level) ** 2
    n = noise.numel()
    assert abs(float(noise.mean())) < 4 * math.sqrt(var / n)
    assert abs(float(noise.var()) - var) < 4 * var * math.sqrt(2 / (n - 1))
    torch.testing.assert_close(
        DisplayNoise(std=std, relative=relative).variance(x[:1]), torch.full((1, *shape), var)
    )


def test_noise_checks():
    t = DisplayNoise(std=1.0)
    assert t.is_random and not t.is_linear
    with pytest.raises(ValueError, match="no matrix"):
        t.matrix((2, 3, 3))
    with pytest.raises(ValueError, match="one entry per image"):
        t(torch.zeros(2, 2, 3, 3), indices=[0])
    with pytest.raises(ValueError, match="non-negative"):
        t(torch.zeros(1, 2, 3, 3), indices=[-1])
    with pytest.raises(ValueError, match="seed"):
        t(torch.zeros(1, 2, 3, 3), seed=-2)
    for kwargs, name in [
        ({"std": -1.0}, "std"),
        ({"relative": float("nan")}, "relative"),
        ({"key": -1}, "key"),
    ]:
        with pytest.raises(ValueError, match=name):
            DisplayNoise(**kwargs)


def test_identical_views_flag():
    """Operators flagged preserves_identical_views keep equal stereo views equal."""
    same = _images((2, 1, 5, 4)).expand(2, 2, 5, 4).contiguous()
    ops = [
        Identity(),
        Quantize(),
        GSDF(),
        LuminanceLUT(table=[[0, 1.0], [255, 200.0]]),
        Crosstalk(left_to_right=0.1, right_to_left=0.3),
        Compose([Quantize(), GSDF(), Crosstalk()]),
    ]
    for op in ops:
        assert op.preserves_identical_views
        out = op(same)
        assert torch.equal(out[:, 0], out[:, 1]), type(op).__name__
    noisy = DisplayNoise(std=0.1)
    assert not noisy.preserves_identical_views
    assert not Compose([Crosstalk(), noisy]).preserves_identical_views
    assert not torch.equal(*noisy(same).unbind(1))


def test_instantiates_from_a_hydra_config(tmp_path):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    (tmp_path / "lut.csv").write_text("0,0.5\n255,300\n")
    cfg = OmegaConf.create(
        {
            "_target_": "torchstereo.display.Compose",
            "ops": [
                {"_target_": "torchstereo.display.Quantize", "bits": 8},
                {
                    "_target_": "torchstereo.display.LuminanceLUT",
                    "csv_path": str(tmp_path / "lut.csv"),
                },
                {"_target_": "torchstereo.display.Crosstalk", "left_to_right": 0.02},
                {"_target_": "torchstereo.display.DisplayNoise", "std": 0.1, "relative": 0.01},
            ],
        }
    )
    t = instantiate(cfg, _convert_="all")
    assert isinstance(t, Compose) and len(t) == 4 and t.is_random and not t.is_linear
    x = _images()
    q, lut, xtalk, noise = t.ops
    assert lut(torch.full((1, 1, 1, 1), -4.0)).item() == 0.5  # level 0 reads the CSV
    by_hand = noise(xtalk(lut(q(x))), indices=range(3), seed=2)
    assert torch.equal(t(x, indices=range(3), seed=2), by_hand)


def test_display_operators_take_numpy_images_as_tensors():
    from torchstereo.display import Crosstalk, Quantize

    images = np.random.default_rng(0).normal(size=(3, 2, 4, 5)).astype(np.float32)
    for op in (Quantize(bits=6), Crosstalk(left_to_right=0.05, right_to_left=0.02)):
        expected = op(torch.from_numpy(images.copy()))
        assert torch.equal(op(images), expected)
