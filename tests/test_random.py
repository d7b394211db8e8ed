"""torchstereo.random: the per-index streams of volumes, display noise and internal noise."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from torchstereo.random import (
    index_generators,
    index_keys,
    standard_normal,
    volume_generator,
    volume_keys,
)

M64 = 2**64 - 1


def _mix(z: int) -> int:
    """SplitMix64 finaliser on Python ints (Steele, Lea & Flood 2014), written out here."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return z ^ (z >> 31)


def _key(seed: int, stream: int, index: int, tag: str | None = None, key: int = 0) -> int:
    """The documented key chain, field by field, with the digits-of-pi constants."""
    h = _mix(seed ^ 0x243F6A8885A308D3)
    if tag is not None:
        word = int.from_bytes(hashlib.blake2b(tag.encode(), digest_size=8).digest(), "little")
        h = _mix(h ^ _mix(word ^ 0x082EFA98EC4E6C89))
        h = _mix(h ^ _mix(key ^ 0x452821E638D01377))
    h = _mix(h ^ _mix(stream ^ 0x13198A2E03707344))
    return _mix(h ^ _mix(index ^ 0xA4093822299F31D0))


def test_volume_keys_and_draws_are_the_published_ones():
    """The volume streams are pinned: published results depend on every bit of them."""
    assert [int(k) for k in volume_keys(0, 1, [0, 7, 2**40])] == [
        0xB5C1D769C02C08D9,
        0x3B6DFE1047347839,
        0xC4BD2DE7499DA281,
    ]
    assert int(volume_keys(2**64 - 1, 3, [5])[0]) == 0xD5C0F4E2904E90C9
    draws = torch.rand(3, generator=volume_generator(0, 1, 7), dtype=torch.float64).tolist()
    assert draws == [0.3256607507592765, 0.26332979041471627, 0.8963990963645893]


@pytest.mark.parametrize(
    "seed, stream, tag, key",
    [
        (0, 0, None, 0),
        (2**63 + 5, 1, None, 0),
        (3, 1, "display-noise", 0),
        (2**64 - 1, 2**40, "internal-noise", 7),
    ],
)
def test_keys_follow_the_documented_chain(seed, stream, tag, key):
    indices = [0, 1, 12345, 2**63 - 1]
    got = [int(k) for k in index_keys(seed, stream, indices, tag=tag, key=key)]
    assert got == [_key(seed, stream, i, tag, key) for i in indices]


def test_tags_and_keys_are_separate_stream_families():
    families = [(None, 0), ("display-noise", 0), ("display-noise", 1), ("internal-noise", 0)]
    keys = np.concatenate(
        [
            index_keys(seed, 0, range(500), tag=tag, key=key)
            for seed in (0, 2**32)
            for tag, key in families
        ]
    )
    assert np.unique(keys).size == keys.size


def test_tagged_seeds_use_all_64_bits():
    a = standard_normal((16,), 5, 0, [0], tag="display-noise")
    assert not torch.equal(a, standard_normal((16,), 5 + 2**32, 0, [0], tag="display-noise"))
    assert not torch.equal(a, standard_normal((16,), 5 + 2**63, 0, [0], tag="display-noise"))
    assert torch.equal(a, standard_normal((16,), 5, 0, [0], tag="display-noise"))


def test_draws_do_not_depend_on_the_batch():
    whole = standard_normal((2, 3), 9, 1, range(10), tag="t", key=2)
    perm = [7, 2, 9, 0]
    assert torch.equal(standard_normal((2, 3), 9, 1, perm, tag="t", key=2), whole[perm])
    assert torch.equal(standard_normal((2, 3), 9, 1, [4], tag="t", key=2), whole[4:5])
    gens = index_generators(9, 1, [3, 3], tag="t", key=2)
    assert torch.equal(torch.rand(4, generator=gens[0]), torch.rand(4, generator=gens[1]))


def test_checks():
    with pytest.raises(ValueError, match="seed"):
        index_keys(2**64, 0, [0])
    with pytest.raises(ValueError, match="stream"):
        index_keys(0, -1, [0])
    with pytest.raises(ValueError, match="indices"):
        index_keys(0, 0, [0.5])
    with pytest.raises(ValueError, match="needs a tag"):
        index_keys(0, 0, [0], key=1)
    with pytest.raises(ValueError, match="tag"):
        index_keys(0, 0, [0], tag="")
    with pytest.raises(ValueError, match="tag"):
        standard_normal((2,), 0, 0, [0], tag=None)


# ---------------------------------------------------------------------------- Philox4x32-10

# Random123's known-answer vectors for philox4x32 with 10 rounds (its tests/kat_vectors):
# counter (4 words), key (2 words), output (4 words).
PHILOX_KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    (
        (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344),
        (0xA4093822, 0x299F31D0),
        (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1),
    ),
]


@pytest.mark.parametrize("counter, key, expected", PHILOX_KAT)
def test_philox_reproduces_the_published_known_answers(counter, key, expected):
    from torchstereo.random import philox4x32

    words = philox4x32(torch.tensor(counter), torch.tensor(key))
    assert words.dtype == torch.int64 and words.tolist() == list(expected)


def test_philox_high_and_low_words_are_exact_for_any_32_bit_words():
    from torchstereo.random import PHILOX_MULTIPLIERS, _mulhilo

    rng = np.random.default_rng(0)
    words = [0, 1, 0xFFFF, 0x10000, 0xFFFFFFFF, *rng.integers(0, 2**32, 200).tolist()]
    for multiplier in PHILOX_MULTIPLIERS:
        hi, lo = _mulhilo(multiplier, torch.tensor(words, dtype=torch.int64))
        assert hi.tolist() == [(multiplier * w) >> 32 for w in words]
        assert lo.tolist() == [(multiplier * w) & 0xFFFFFFFF for w in words]


def _philox_words(key: int, blocks: int) -> np.ndarray:
    """Word blocks 0 … blocks − 1 of one 64-bit key, (blocks, 4) uint64."""
    from torchstereo.random import philox4x32

    counter = torch.zeros(blocks, 4, dtype=torch.int64)
    counter[:, 0] = torch.arange(blocks)
    key_words = torch.tensor([key & 0xFFFFFFFF, key >> 32])
    return philox4x32(counter, key_words).numpy().astype(np.uint64)


def test_philox_normals_are_the_box_muller_pairs_of_the_words():
    from torchstereo.random import philox_normal_

    keys = volume_keys(3, 1, [0, 7, 2**40])
    out = philox_normal_(torch.empty(3, 10), keys)
    for row, key in enumerate(keys.tolist()):
        words = _philox_words(key, 3)  # 12 normals, the first 10 kept
        uniform = ((words >> np.uint64(8)).astype(np.float64) + 0.5) / 2**24
        radius = np.sqrt(-2.0 * np.log(uniform[:, 0::2]))
        angle = 2.0 * np.pi * uniform[:, 1::2]
        expected = np.stack((radius * np.cos(angle), radius * np.sin(angle)), -1).reshape(-1)
        np.testing.assert_allclose(out[row].numpy(), expected[:10], rtol=2e-6, atol=2e-6)


def test_philox_normals_are_standard_normal_and_independent():
    from scipy import stats

    from torchstereo.random import philox_normal_

    rows, n = 16, 1 << 16
    z = philox_normal_(torch.empty(rows, n), volume_keys(0, 0, range(rows))).double()
    count = rows * n
    flat = z.flatten().numpy()
    assert abs(flat.mean()) < 4 / count**0.5
    assert abs(flat.var() - 1) < 4 * (2 / count) ** 0.5
    assert abs(stats.skew(flat)) < 4 * (6 / count) ** 0.5
    assert abs(stats.kurtosis(flat)) < 4 * (24 / count) ** 0.5
    # Kolmogorov–Smirnov distance below its 0.1% critical value 1.95/√n
    assert stats.kstest(flat, "norm").statistic < 1.95 / count**0.5
    # the two normals of a Box–Muller pair, the two pairs of a block, and neighbouring rows
    for a, b in ((z[:, 0::4], z[:, 1::4]), (z[:, 0::4], z[:, 2::4]), (z[:-1], z[1:])):
        r = float(torch.corrcoef(torch.stack((a.flatten(), b.flatten())))[0, 1])
        assert abs(r) < 4 / a.numel() ** 0.5


def test_philox_normals_depend_on_the_key_alone():
    from torchstereo import random as module
    from torchstereo.random import philox_normal_

    keys = volume_keys(5, 0, range(6))
    whole = philox_normal_(torch.empty(6, 37), keys, mean=2.0, std=3.0)
    one = philox_normal_(torch.empty(1, 37), keys[4:5], mean=2.0, std=3.0)
    shorter = philox_normal_(torch.empty(6, 30), keys, mean=2.0, std=3.0)
    assert torch.equal(one[0], whole[4]) and torch.equal(shorter, whole[:, :30])
    saved = module._PHILOX_CPU_CHUNK_WORDS
    module._PHILOX_CPU_CHUNK_WORDS = 40  # one row per chunk
    try:
        assert torch.equal(philox_normal_(torch.empty(6, 37), keys, 2.0, 3.0), whole)
    finally:
        module._PHILOX_CPU_CHUNK_WORDS = saved
    other = philox_normal_(torch.empty(6, 37), volume_keys(5, 1, range(6)), 2.0, 3.0)
    assert not torch.equal(other, whole)


def test_philox_normal_checks_its_arguments():
    from torchstereo.random import philox_normal_

    with pytest.raises(ValueError, match="float32"):
        philox_normal_(torch.empty(2, 4, dtype=torch.float64), volume_keys(0, 0, range(2)))
    with pytest.raises(ValueError, match="keys"):
        philox_normal_(torch.empty(2, 4), volume_keys(0, 0, range(3)))
    assert philox_normal_(torch.empty(0, 4), volume_keys(0, 0, [])).shape == (0, 4)


def test_philox_normals_are_made_on_the_device_of_out():
    from torchstereo.random import philox_normal_

    out = philox_normal_(torch.empty(3, 8, device="meta"), volume_keys(0, 0, range(3)))
    assert out.device.type == "meta"  # values are not known on meta: nothing was read back
