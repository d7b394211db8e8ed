"""Per-volume random streams: volume ``i`` of stream ``s`` depends only on ``(seed, s, i)``.

Every random number that goes into a volume comes from that volume's own ``torch.Generator``,
built from the triple ``(seed, stream, index)`` alone. The volumes therefore do not depend on
the batch size, on the order of the indices or on how indices are split between processes
(DESIGN "Reproducibility"): a process that samples indices ``[0, 1000)`` and two processes
that sample ``[0, 500)`` and ``[500, 1000)`` produce the same 1000 volumes.

Streams. The class of an image is the ``stream`` argument: stream 0 holds the signal-absent
images and stream 1 the signal-present ones (any non-negative int is allowed, e.g. for
extra validation sets). Volume ``i`` of stream 0 and volume ``i`` of stream 1 get unrelated
generators, so signal-absent and signal-present backgrounds are independent even though both
classes count their images from 0.

Why not ``Generator.manual_seed(hash)``: PyTorch's CPU generator (MT19937) keeps only the low
32 bits of a seed (``manual_seed(s)`` and ``manual_seed(s + 2**32)`` give the same stream), so
per-volume seeds would collide by the birthday bound (about a 40 % chance of two identical
volumes among 60,000). Instead, the triple is hashed to a 64-bit key with the SplitMix64
finaliser (Steele, Lea & Flood, OOPSLA 2014), and the key seeds a SplitMix64 sequence that
fills all 624 words of the Mersenne-Twister state (as NumPy seeds MT19937). Two different
triples share a stream with probability about 2**-64 per pair.

Random numbers are drawn on the CPU whatever the ``device`` of a background's ``sample``;
only the deterministic evaluation runs on the device, so a volume is the same on every device
up to floating-point round-off. Streams are tied to PyTorch's MT19937 and its samplers
(``normal_``, ``rand``, ``poisson``, ``binomial``): another PyTorch version may draw
different (equally valid) volumes.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from torchstereo.volumes._checks import as_indices, as_uint64

__all__ = ["volume_generator", "volume_generators", "volume_keys"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)
# Domain-separation constants (hexadecimal digits of pi), one per field of the triple.
_SALT_SEED = np.uint64(0x243F6A8885A308D3)
_SALT_STREAM = np.uint64(0x13198A2E03707344)
_SALT_INDEX = np.uint64(0xA4093822299F31D0)

_MT_WORDS = 624  # 32-bit words of MT19937 state
_HEADER = 24  # bytes before the state words in PyTorch's CPU generator state


def _mix64(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser: a bijection of uint64 with full avalanche."""
    with np.errstate(over="ignore"):
        z = (z ^ (z >> np.uint64(30))) * _MUL1
        z = (z ^ (z >> np.uint64(27))) * _MUL2
    return z ^ (z >> np.uint64(31))


def volume_keys(seed: int, stream: int, indices) -> np.ndarray:
    """64-bit keys of the volumes ``indices`` of ``stream`` under ``seed``: uint64 ``(B,)``."""
    seed = as_uint64("seed", seed)
    stream = as_uint64("stream", stream)
    index = as_indices(indices).numpy().astype(np.uint64)
    h = _mix64(np.uint64(seed) ^ _SALT_SEED)
    h = _mix64(h ^ _mix64(np.uint64(stream) ^ _SALT_STREAM))
    return _mix64(h ^ _mix64(index ^ _SALT_INDEX))


def _state_words(keys: np.ndarray) -> np.ndarray:
    """MT19937 state words from each key's SplitMix64 sequence: uint32 ``(B, 624)``."""
    steps = np.arange(1, _MT_WORDS // 2 + 1, dtype=np.uint64)
    with np.errstate(over="ignore"):
        states = keys[:, None] + steps[None, :] * _GOLDEN
    return np.ascontiguousarray(_mix64(states)).view(np.uint32)


def _init_genrand(seed: int) -> np.ndarray:
    """MT19937 ``init_genrand`` (Matsumoto & Nishimura 1998): the state a 32-bit seed gives."""
    words = [seed & 0xFFFFFFFF]
    for k in range(1, _MT_WORDS):
        prev = words[-1]
        words.append((1812433253 * (prev ^ (prev >> 30)) + k) & 0xFFFFFFFF)
    return np.array(words, dtype=np.uint64)


@functools.lru_cache(maxsize=1)
def _state_template() -> np.ndarray:
    """A freshly seeded CPU generator state, after checking the layout this module writes.

    Layout (PyTorch's ``CPUGeneratorImplState``): uint64 initial seed, int32 ``left``, int32
    ``seeded``, uint64 ``next``, then 624 uint64 slots holding the 32-bit MT19937 words.
    """
    probe = 0x2545F491
    state = torch.Generator().manual_seed(probe).get_state().numpy().copy()
    end = _HEADER + 8 * _MT_WORDS
    ok = state.size >= end
    if ok:
        header = state[:_HEADER]
        ok = (
            int(header[0:8].view("<u8")[0]) == probe
            and tuple(header[8:16].view("<i4")) == (1, 1)
            and int(header[16:24].view("<u8")[0]) == 0
            and np.array_equal(state[_HEADER:end].view("<u8"), _init_genrand(probe))
        )
    if not ok:
        raise RuntimeError(
            "this PyTorch version stores its CPU generator state in an unexpected layout; "
            "torchstereo.volumes.random needs updating to build per-volume generators"
        )
    return state


def volume_generators(seed: int, stream: int, indices) -> list[torch.Generator]:
    """One CPU ``torch.Generator`` per index, each determined by ``(seed, stream, index)`` only.

    Args:
        seed: run seed, an int in ``[0, 2**64)``.
        stream: class stream (0 signal-absent, 1 signal-present), an int in ``[0, 2**64)``.
        indices: 1-D non-negative integer indices (tensor, array, sequence or range).

    Returns:
        ``len(indices)`` generators in the order of ``indices``.
    """
    keys = volume_keys(seed, stream, indices)
    template = _state_template()
    states = np.repeat(template[None, :], keys.size, axis=0)
    states[:, 0:8].view("<u8")[:, 0] = keys
    states[:, _HEADER : _HEADER + 8 * _MT_WORDS].view("<u8")[:] = _state_words(keys)
    generators = []
    for row in states:
        # One tensor per NumPy row (no storage offset: ``set_state`` reads from the start of
        # the tensor's storage).
        generator = torch.Generator()
        generator.set_state(torch.from_numpy(row))
        generators.append(generator)
    return generators


def volume_generator(seed: int, stream: int, index: int) -> torch.Generator:
    """The generator of a single volume (see :func:`volume_generators`)."""
    return volume_generators(seed, stream, [index])[0]
