"""Per-index random streams: item ``i`` of stream ``s`` depends only on ``(seed, s, i)``.

Every random number of a run comes from this module. An image's volume, its display noise
(``torchstereo.display.DisplayNoise``) and the internal noise on its channel outputs
(``torchstereo.channels.InternalNoise``) each come from the image's own ``torch.Generator``,
built from ``(seed, stream, index)`` and a name of what is drawn, and from nothing else. The
results therefore do not depend on the batch size, on the order of the indices or on how
indices are split between processes: a process that samples indices ``[0, 1000)`` and two
processes that sample ``[0, 500)`` and ``[500, 1000)`` produce the same 1000 images.

Streams. The class of an image is the ``stream`` argument: stream 0 holds the signal-absent
images and stream 1 the signal-present ones (any int in ``[0, 2**64)`` is allowed, e.g. for
extra validation or training sets). Image ``i`` of stream 0 and image ``i`` of stream 1 get
unrelated generators, so signal-absent and signal-present images are independent even though
both classes count their images from 0.

Tags. The volumes are the untagged streams. Any other random quantity names itself with a
``tag`` (``"display-noise"``, ``"internal-noise"``) and a ``key`` (a non-negative int that
tells two operators of the same kind apart); every ``(tag, key)`` is a stream family of its
own, unrelated to the volumes and to every other ``(tag, key)``.

Why not ``Generator.manual_seed(hash)``: PyTorch's CPU generator (MT19937) keeps only the low
32 bits of a seed (``manual_seed(s)`` and ``manual_seed(s + 2**32)`` give the same stream), so
per-image seeds would collide by the birthday bound (about a 40 % chance of two identical
images among 60,000), and run seeds ``s`` and ``s + 2**32`` would share their draws. Instead
the fields are hashed to a 64-bit key with the SplitMix64 finaliser ``m`` (Steele, Lea &
Flood, OOPSLA 2014), each field first xor-ed with its own constant ``c`` and mixed,

    h = m(seed ⊕ c_seed),
    h ← m(h ⊕ m(tag ⊕ c_tag)),  h ← m(h ⊕ m(key ⊕ c_key))   (tagged streams only),
    h ← m(h ⊕ m(stream ⊕ c_stream)),  key(i) = m(h ⊕ m(i ⊕ c_index)),

with ``tag`` the 64-bit BLAKE2b digest of the tag's name, and the key seeds a SplitMix64
sequence that fills all 624 words of the Mersenne-Twister state (as NumPy seeds MT19937). Two
different inputs share a stream with probability about 2**-64 per pair.

Random numbers are drawn on the CPU whatever the device they are used on; only the
deterministic evaluation runs on the device, so an image is the same on every device up to
floating-point round-off. Streams are tied to PyTorch's MT19937 and its samplers
(``normal_``, ``rand``, ``randn``, ``poisson``, ``binomial``): another PyTorch version may draw
different (equally valid) numbers.

Counter-based normals on any device. :func:`philox_normal_` fills a batch with the standard
normals of Philox4x32-10 (Salmon, Moraes, Dror & Shaw, SC'11), keyed by the same 64-bit item
keys: word block j of item b is ``philox4x32((j, 0, 0, 0), key_b)``, and each block's four
words give four normals by the Box–Muller transform. The words are integer arithmetic, the
same bits on every device and in every torch version; the normals agree across devices up to
the round-off of ``log``, ``sqrt``, ``cos`` and ``sin``. These are other numbers than the
MT19937 streams' (an equally valid realisation), made where the tensor lives: on a GPU
nothing is drawn on the host or copied from it.
"""

from __future__ import annotations

import functools
import hashlib
import math
import numbers
from collections.abc import Sequence

import numpy as np
import torch

from torchstereo.devices import to_device

__all__ = [
    "as_indices",
    "as_uint64",
    "index_generators",
    "index_keys",
    "philox4x32",
    "philox_normal_",
    "standard_normal",
    "volume_generator",
    "volume_generators",
    "volume_keys",
]

UINT64_LIMIT = 2**64

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)
# Domain-separation constants (hexadecimal digits of pi), one per field of the key.
_SALT_SEED = np.uint64(0x243F6A8885A308D3)
_SALT_STREAM = np.uint64(0x13198A2E03707344)
_SALT_INDEX = np.uint64(0xA4093822299F31D0)
_SALT_TAG = np.uint64(0x082EFA98EC4E6C89)
_SALT_KEY = np.uint64(0x452821E638D01377)

_MT_WORDS = 624  # 32-bit words of MT19937 state
_HEADER = 24  # bytes before the state words in PyTorch's CPU generator state


def _mix64(z: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser: a bijection of uint64 with full avalanche."""
    with np.errstate(over="ignore"):
        z = (z ^ (z >> np.uint64(30))) * _MUL1
        z = (z ^ (z >> np.uint64(27))) * _MUL2
    return z ^ (z >> np.uint64(31))


def as_indices(indices, *, name: str = "indices") -> torch.Tensor:
    """``indices`` (1-D integer tensor, array, sequence or range) as a CPU int64 tensor.

    Floating-point and boolean inputs are refused rather than silently truncated; every index
    must be a non-negative int below 2**63.
    """
    if isinstance(indices, range):
        if len(indices) and min(indices[0], indices[-1]) < 0:
            raise ValueError(f"{name} must be non-negative, got {indices!r}")
        return torch.arange(indices.start, indices.stop, indices.step, dtype=torch.int64)
    if isinstance(indices, torch.Tensor):
        tensor = indices.detach().cpu()
    elif isinstance(indices, np.ndarray):
        if indices.dtype.kind not in "iu":
            raise ValueError(f"{name} must have an integer dtype, got {indices.dtype}")
        if indices.dtype == np.uint64 and indices.size and indices.max() >= 2**63:
            raise ValueError(f"{name} must be < 2**63")
        tensor = torch.from_numpy(indices.astype(np.int64))
    elif isinstance(indices, Sequence) and not isinstance(indices, (str, bytes)):
        if not all(isinstance(i, numbers.Integral) and not isinstance(i, bool) for i in indices):
            raise ValueError(f"{name} must contain only ints, got {list(indices)[:8]!r}")
        if any(not 0 <= int(i) < 2**63 for i in indices):
            raise ValueError(f"{name} must be non-negative ints below 2**63")
        tensor = torch.tensor([int(i) for i in indices], dtype=torch.int64)
    else:
        raise ValueError(f"{name} must be a 1-D integer tensor, sequence or range, got {indices!r}")
    if tensor.dtype == torch.bool or tensor.dtype.is_floating_point or tensor.dtype.is_complex:
        raise ValueError(f"{name} must have an integer dtype, got {tensor.dtype}")
    if tensor.dim() != 1:
        raise ValueError(f"{name} must be 1-D, got shape {tuple(tensor.shape)}")
    tensor = tensor.to(torch.int64)
    if tensor.numel() and int(tensor.min()) < 0:
        raise ValueError(f"{name} must be non-negative, got minimum {int(tensor.min())}")
    return tensor


def as_uint64(name: str, value: int) -> int:
    """A seed-like non-negative Python int below 2**64."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be a non-negative int, got {value!r}")
    value = int(value)
    if not 0 <= value < UINT64_LIMIT:
        raise ValueError(f"{name} must be in [0, 2**64), got {value}")
    return value


def _tag_word(tag: str) -> np.uint64:
    """The 64-bit BLAKE2b digest of a tag's name."""
    if not isinstance(tag, str) or not tag:
        raise ValueError(f"tag must be a non-empty string, got {tag!r}")
    digest = hashlib.blake2b(tag.encode(), digest_size=8).digest()
    return np.uint64(int.from_bytes(digest, "little"))


def index_keys(
    seed: int, stream: int, indices, *, tag: str | None = None, key: int = 0
) -> np.ndarray:
    """64-bit keys of the items ``indices`` of ``stream`` under ``seed``: uint64 ``(B,)``.

    ``tag=None`` gives the volumes' keys (``key`` must then be 0); a tag and key give the
    keys of that random quantity (module docstring).
    """
    seed = as_uint64("seed", seed)
    stream = as_uint64("stream", stream)
    key = as_uint64("key", key)
    index = as_indices(indices).numpy().astype(np.uint64)
    h = _mix64(np.uint64(seed) ^ _SALT_SEED)
    if tag is not None:
        h = _mix64(h ^ _mix64(_tag_word(tag) ^ _SALT_TAG))
        h = _mix64(h ^ _mix64(np.uint64(key) ^ _SALT_KEY))
    elif key:
        raise ValueError(f"key {key} needs a tag: the volume streams are untagged")
    h = _mix64(h ^ _mix64(np.uint64(stream) ^ _SALT_STREAM))
    return _mix64(h ^ _mix64(index ^ _SALT_INDEX))


def volume_keys(seed: int, stream: int, indices) -> np.ndarray:
    """64-bit keys of the volumes ``indices`` of ``stream`` under ``seed``: uint64 ``(B,)``."""
    return index_keys(seed, stream, indices)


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
            "torchstereo.random needs updating to build per-index generators"
        )
    return state


def _generators(keys: np.ndarray) -> list[torch.Generator]:
    """One CPU generator per key, its MT19937 state filled from the key's SplitMix64 sequence."""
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


def index_generators(
    seed: int, stream: int, indices, *, tag: str | None = None, key: int = 0
) -> list[torch.Generator]:
    """One CPU ``torch.Generator`` per index, determined by ``(seed, stream, index)`` and
    ``(tag, key)`` only (:func:`index_keys`); in the order of ``indices``."""
    return _generators(index_keys(seed, stream, indices, tag=tag, key=key))


def volume_generators(seed: int, stream: int, indices) -> list[torch.Generator]:
    """One CPU ``torch.Generator`` per index, each determined by ``(seed, stream, index)`` only.

    Args:
        seed: run seed, an int in ``[0, 2**64)``.
        stream: class stream (0 signal-absent, 1 signal-present), an int in ``[0, 2**64)``.
        indices: 1-D non-negative integer indices (tensor, array, sequence or range).

    Returns:
        ``len(indices)`` generators in the order of ``indices``.
    """
    return index_generators(seed, stream, indices)


def volume_generator(seed: int, stream: int, index: int) -> torch.Generator:
    """The generator of a single volume (see :func:`volume_generators`)."""
    return volume_generators(seed, stream, [index])[0]


def standard_normal(
    shape: Sequence[int], seed: int, stream: int, indices, *, tag: str, key: int = 0
) -> torch.Tensor:
    """Standard normal float32 draws ``Tensor[len(indices), *shape]``, row b from the
    generator of ``indices[b]`` under ``(tag, key)`` (:func:`index_generators`).

    Drawn on the CPU so that the numbers do not depend on the device they are used on.
    """
    if tag is None:
        raise ValueError("standard_normal needs a tag: the untagged streams are the volumes'")
    shape = tuple(int(s) for s in shape)
    generators = index_generators(seed, stream, indices, tag=tag, key=key)
    out = torch.empty((len(generators), *shape), dtype=torch.float32)
    for row, generator in enumerate(generators):
        torch.randn(shape, generator=generator, out=out[row])
    return out


# ---------------------------------------------------------------------------- Philox4x32-10

#: Philox4x32's multipliers and the Weyl increments of its key (Salmon et al. 2011, Table 2).
PHILOX_MULTIPLIERS = (0xD2511F53, 0xCD9E8D57)
PHILOX_KEY_STEPS = (0x9E3779B9, 0xBB67AE85)
PHILOX_ROUNDS = 10
_WORD = 0xFFFFFFFF
#: Philox words of a chunk of :func:`philox_normal_` off the CPU (int64 temporaries of about
#: 256 MiB each) and on it, where chunks of 8 MiB temporaries ran faster (docs/RESULTS.md,
#: "Measurements behind the code's choices").
_PHILOX_CHUNK_WORDS = 1 << 25
_PHILOX_CPU_CHUNK_WORDS = 1 << 20


def _mulhilo(multiplier: int, word: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """High and low 32-bit words of ``multiplier · word`` (both < 2**32), in int64 without
    overflow: the word is split into 16-bit halves, so no partial product reaches 2**63."""
    low_half = multiplier * (word & 0xFFFF)  # < 2**48
    high_half = multiplier * (word >> 16)  # < 2**48
    t = low_half + ((high_half & 0xFFFF) << 16)  # < 2**49
    return (t >> 32) + (high_half >> 16), t & _WORD


def philox4x32(counter: torch.Tensor, key: torch.Tensor, rounds: int = PHILOX_ROUNDS):
    """The Philox4x32-R block function (Salmon et al. 2011), on any device.

    Args:
        counter: int64 ``(..., 4)`` 32-bit words (values in ``[0, 2**32)``).
        key: int64 ``(..., 2)`` 32-bit words, broadcast against ``counter``.
        rounds: R (10 is the standard, crush-resistant choice).

    Returns:
        int64 ``(..., 4)`` 32-bit words. Round r maps ``(c0, c1, c2, c3)`` to
        ``(hi(M1·c2) ⊕ c1 ⊕ k0, lo(M1·c2), hi(M0·c0) ⊕ c3 ⊕ k1, lo(M0·c0))``, and the key
        steps by the Weyl increments between rounds.
    """
    c0, c1, c2, c3 = counter.unbind(-1)
    k0, k1 = key.unbind(-1)
    (m0, m1), (w0, w1) = PHILOX_MULTIPLIERS, PHILOX_KEY_STEPS
    for r in range(rounds):
        if r:
            k0, k1 = (k0 + w0) & _WORD, (k1 + w1) & _WORD
        hi0, lo0 = _mulhilo(m0, c0)
        hi1, lo1 = _mulhilo(m1, c2)
        c0, c1, c2, c3 = hi1 ^ c1 ^ k0, lo1, hi0 ^ c3 ^ k1, lo0
    return torch.stack(torch.broadcast_tensors(c0, c1, c2, c3), dim=-1)


def philox_normal_(out: torch.Tensor, keys: np.ndarray, mean: float = 0.0, std: float = 1.0):
    """Fill float32 ``out`` ``(B, n)`` with ``mean + std·z``, row b the standard normals of
    Philox4x32-10 under the 64-bit ``keys[b]`` (uint64 ``(B,)``, e.g. :func:`volume_keys`).

    Word block j = 0 … ⌈n/4⌉ − 1 of a row is ``philox4x32((j, 0, 0, 0), (lo32(key), hi32(key)))``.
    Each pair of words (a, b) gives ``u = (⌊a/2⁸⌋ + ½)·2⁻²⁴`` and ``v = (⌊b/2⁸⌋ + ½)·2⁻²⁴``, both
    exact in float32 and inside (0, 1), and the Box–Muller pair ``r·cos 2πv``, ``r·sin 2πv`` with
    ``r = sqrt(−2 ln u)``: words (0, 1) give normals 4j and 4j + 1, words (2, 3) give 4j + 2 and
    4j + 3. |z| ≤ sqrt(2 ln 2²⁵) ≈ 5.89. Runs on ``out``'s device, in chunks of rows; the
    keys are copied to it once (without waiting for the device).
    """
    if out.dim() != 2 or out.dtype != torch.float32:
        raise ValueError(f"out must be a float32 (B, n) tensor, got {out.dtype} {tuple(out.shape)}")
    keys = np.ascontiguousarray(keys, dtype=np.uint64)
    if keys.shape != (out.shape[0],):
        raise ValueError(f"keys must be ({out.shape[0]},) uint64, got shape {keys.shape}")
    batch, n = out.shape
    if batch == 0 or n == 0:
        return out
    device = out.device
    key_words = to_device(torch.from_numpy(keys.view(np.int64).copy()), device)
    key_words = torch.stack((key_words & _WORD, (key_words >> 32) & _WORD), dim=-1)
    blocks = -(-n // 4)
    counter = torch.zeros(blocks, 4, dtype=torch.int64, device=device)
    counter[:, 0] = torch.arange(blocks, dtype=torch.int64, device=device)
    chunk = _PHILOX_CPU_CHUNK_WORDS if device.type == "cpu" else _PHILOX_CHUNK_WORDS
    rows = max(1, chunk // (4 * blocks))
    scale = 2.0**-24
    for first in range(0, batch, rows):
        words = philox4x32(counter, key_words[first : first + rows, None, :])  # (c, blocks, 4)
        uniform = ((words >> 8).to(torch.float32) + 0.5).mul_(scale)
        radius = uniform[..., 0::2].log_().mul_(-2.0).sqrt_()  # (c, blocks, 2)
        angle = uniform[..., 1::2].mul_(2.0 * math.pi)
        normals = torch.stack((radius * angle.cos(), radius * angle.sin()), dim=-1)
        normals = normals.view(words.shape[0], 4 * blocks)[:, :n]
        out[first : first + rows].copy_(normals.mul_(std).add_(mean))
    return out
