"""K′ (Eq. 25–27): white noise spots, stationary profiles, the loop reference, stereo stacking."""

from __future__ import annotations

import pytest
import torch

from torchstereo.stats import kprime, kprime_stereo
from torchstereo.testing import kprime_reference


def _stationary(width: int, height: int, profile) -> torch.Tensor:
    """K[(y, x), (y', x')] = profile(y' − y, x' − x) for a row-by-row flattened image."""
    y = torch.arange(height).repeat_interleave(width)
    x = torch.arange(width).repeat(height)
    return profile(y[None, :] - y[:, None], x[None, :] - x[:, None]).to(torch.float64)


def test_white_noise_is_a_single_centre_spot():
    out = kprime(2.5 * torch.eye(7 * 5), width=7, height=5)
    assert out.shape == (9, 13)
    expected = torch.zeros(9, 13, dtype=torch.float64)
    expected[4, 6] = 2.5
    assert torch.equal(out, expected)


def test_stationary_covariance_recovers_its_profile():
    width, height = 9, 6

    def profile(dy, dx):  # anisotropic Gaussian, so a swapped axis would show
        return torch.exp(-(dy.double() ** 2) / 8.0 - dx.double() ** 2 / 2.0)

    out = kprime(_stationary(width, height, profile), width, height)
    dy = torch.arange(-(height - 1), height)[:, None].expand(-1, 2 * width - 1)
    dx = torch.arange(-(width - 1), width)[None, :].expand(2 * height - 1, -1)
    assert torch.allclose(out, profile(dy, dx), rtol=1e-14, atol=0)


def test_vectorized_matches_loop_reference_on_a_general_matrix():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(12, 12, generator=g, dtype=torch.float64)
    k = a @ a.T
    out = kprime(k, width=4, height=3)
    assert torch.allclose(out, kprime_reference(k, width=4, height=3), rtol=1e-13, atol=1e-13)
    assert out[2, 3] == pytest.approx(float(k.diagonal().mean()), rel=1e-14)  # K′[0, 0]
    assert torch.allclose(out, out.flip(0, 1), rtol=1e-13, atol=1e-13)  # point symmetric
    # one offset by hand: dy = 1, dx = -2 pairs (y, x) -> (y + 1, x - 2), x in {2, 3}, y in {0, 1}
    pairs = [(y * 4 + x, (y + 1) * 4 + x - 2) for y in (0, 1) for x in (2, 3)]
    assert out[3, 1] == pytest.approx(sum(float(k[i, j]) for i, j in pairs) / 4, rel=1e-13)


@pytest.mark.parametrize("width, height", [(1, 5), (6, 1), (5, 14)])
def test_the_block_diagonal_sums_match_the_loop_reference(width, height):
    """Thin and stacked shapes (a stereo pair of 5 × 7 views is 5 × 14)."""
    g = torch.Generator().manual_seed(width * 100 + height)
    a = torch.randn(width * height, width * height + 3, generator=g, dtype=torch.float64)
    k = a @ a.T
    reference = kprime_reference(k, width=width, height=height)
    assert torch.allclose(kprime(k, width, height), reference, rtol=1e-13, atol=1e-12)


def test_stereo_white_noise_at_beta_zero_has_three_spots():
    w, h = 5, 4
    view = torch.eye(w * h, dtype=torch.float64)
    k = torch.cat([torch.cat([view, view], 1), torch.cat([view, view], 1)], 0)  # left = right
    out = kprime_stereo(k, width=w, height=h)
    assert out.shape == (4 * h - 1, 2 * w - 1)
    centre = (2 * h - 1, w - 1)
    spots = {tuple(i) for i in (out > 0).nonzero().tolist()}
    assert spots == {centre, (centre[0] - h, centre[1]), (centre[0] + h, centre[1])}
    assert torch.allclose(out[out > 0], torch.ones(3, dtype=torch.float64))
    # independent views: only the centre
    k_independent = torch.eye(2 * w * h, dtype=torch.float64)
    assert int((kprime_stereo(k_independent, width=w, height=h) > 0).sum()) == 1


def test_kprime_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(12, 12\); got \(10, 10\)"):
        kprime(torch.eye(10), width=4, height=3)
    with pytest.raises(ValueError, match="width must be"):
        kprime(torch.eye(4), width=0, height=4)
    with pytest.raises(ValueError, match="n_views must be"):
        kprime_stereo(torch.eye(4), width=2, height=2, n_views=0)
