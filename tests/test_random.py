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
