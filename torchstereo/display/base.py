"""The display operator T (Eq. 7): rendered images g′ → displayed luminance L.

``g′ →S→ (g′¹, …, g′ᵇ) →T→ (L¹, …, Lᵇ)`` (Eq. 7). The paper sets T to the identity
(Eq. 17, ``Lⁱ = T(gⁱ) = gⁱ``); this package adds the display effects the paper lists as
future work (luminance response, quantisation, crosstalk, display noise) as composable
``nn.Module``s, ``T = Tₙ ∘ … ∘ T₁`` (:class:`Compose`).

Every operator maps ``Tensor[B, views, H, W]`` to a tensor of the same shape. Linear members
(``is_linear``) expose their matrix over the observer's data vector — the views one after the
other, each row by row, ``L = Lˡ ⊕ Lʳ`` (Eq. 21) — so that analytic observers still apply:
``K_L = T K_g′ Tᵀ`` and ``Δ_L = T Δ_g′``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from torchstereo._validate import IndexLike, check_image_shape, check_images


class DisplayOperator(nn.Module):
    """Base class of display operators T acting on ``Tensor[B, views, H, W]``.

    Subclasses implement :meth:`forward`; linear ones also :meth:`matrix`. Random members
    draw image ``i``'s randomness from ``(seed, stream, i)`` only (see ``DisplayNoise``);
    deterministic members ignore ``indices``, ``seed`` and ``stream``.
    """

    #: True when the operator is a fixed matrix acting on the data vector.
    is_linear: bool = False
    #: True when the operator draws random numbers (it then uses indices/seed/stream).
    is_random: bool = False
    #: True when identical input views give identical output views (β = 0 stereo pairs stay
    #: pairs of equal images, so an observer may accumulate one view; ``Observer.views_identical``).
    preserves_identical_views: bool = False
    #: True when the operator returns its input unchanged (the paper's Eq. 17).
    is_identity: bool = False
    #: A hash of the data the operator read from a file (a measured map), else ``None``: part
    #: of a run's fingerprint, so that a changed file is never read back as the old result.
    content_fingerprint: str | None = None

    def __call__(self, images, *args, **kwargs) -> Tensor:
        """:meth:`forward`; a NumPy array is taken as the tensor it holds (on the CPU)."""
        if isinstance(images, np.ndarray):
            images = torch.from_numpy(images)
        return super().__call__(images, *args, **kwargs)

    def forward(
        self, images: Tensor, *, indices: IndexLike = None, seed: int = 0, stream: int = 0
    ) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def matrix(self, image_shape: Sequence[int]) -> Tensor:
        """Sparse COO float64 ``[views·H·W, views·H·W]`` matrix of a linear operator.

        Raises ``ValueError`` for non-linear operators.
        """
        raise ValueError(
            f"{type(self).__name__} is not linear and has no matrix; analytic (theoretical) "
            "observers need every display operator to be linear"
        )


def sparse_coo(rows: Tensor, cols: Tensor, values: Tensor, n: int) -> Tensor:
    """Coalesced sparse COO float64 ``[n, n]`` from (row, column, value) triplets."""
    return torch.sparse_coo_tensor(
        torch.stack([rows.to(torch.int64), cols.to(torch.int64)]),
        values.to(torch.float64),
        (n, n),
        check_invariants=True,
    ).coalesce()


def sparse_identity(n: int) -> Tensor:
    """Sparse COO float64 identity ``[n, n]``."""
    idx = torch.arange(n, dtype=torch.int64)
    return sparse_coo(idx, idx, torch.ones(n, dtype=torch.float64), n)


def sparse_product(a: Tensor, b: Tensor) -> Tensor:
    """``a @ b`` for square sparse COO float64 matrices (through ``scipy.sparse``)."""
    import scipy.sparse

    def to_scipy(m: Tensor) -> scipy.sparse.csr_array:
        m = m.coalesce()
        i, j = m.indices().numpy()
        return scipy.sparse.csr_array((m.values().numpy(), (i, j)), shape=tuple(m.shape))

    c = (to_scipy(a) @ to_scipy(b)).tocoo()
    return sparse_coo(
        torch.from_numpy(c.row.astype("int64")),
        torch.from_numpy(c.col.astype("int64")),
        torch.from_numpy(c.data),
        c.shape[0],
    )


class Identity(DisplayOperator):
    """The paper's display operator, Eq. 17: ``L = T(g′) = g′`` (no display degradation).

    Returns its input unchanged (the same tensor object); ``matrix`` is the identity.

    Example:
        >>> import torch
        >>> from torchstereo.display import Identity
        >>> x = torch.randn(4, 2, 32, 32)
        >>> bool(torch.equal(Identity()(x), x))
        True
    """

    is_linear = True
    preserves_identical_views = True
    is_identity = True

    def forward(
        self, images: Tensor, *, indices: IndexLike = None, seed: int = 0, stream: int = 0
    ) -> Tensor:
        check_images(images)
        return images

    def matrix(self, image_shape: Sequence[int]) -> Tensor:
        v, h, w = check_image_shape(image_shape)
        return sparse_identity(v * h * w)


class Compose(DisplayOperator):
    """Composition ``T = Tₙ ∘ … ∘ T₁``: ``ops[0]`` is applied first.

    ``matrix = Mₙ ⋯ M₁`` when every member is linear. ``indices``, ``seed`` and ``stream``
    are passed to every member; two random members with the same ``key`` would draw the same
    numbers, so that is refused.

    Args:
        ops: display operators in the order they act (a list, or a Hydra ``ListConfig`` of
            instantiated operators). An empty list is the identity.

    Example:
        >>> import torch
        >>> from torchstereo.display import Compose, Crosstalk, Quantize
        >>> t = Compose([Crosstalk(left_to_right=0.02), Quantize(bits=8)])
        >>> t(torch.zeros(1, 2, 4, 4)).shape
        torch.Size([1, 2, 4, 4])
    """

    def __init__(self, ops: Iterable[DisplayOperator] = ()) -> None:
        super().__init__()
        members = list(ops)
        for k, op in enumerate(members):
            if not isinstance(op, DisplayOperator):
                raise ValueError(f"ops[{k}] must be a DisplayOperator; got {type(op).__name__}")
        keys = [getattr(op, "key", 0) for op in members if op.is_random]
        if len(keys) != len(set(keys)):
            raise ValueError(
                "ops holds two random display operators with the same key; give each a "
                f"different key so that their draws are independent (keys: {keys})"
            )
        self.ops = nn.ModuleList(members)

    @property
    def is_linear(self) -> bool:  # type: ignore[override]
        return all(op.is_linear for op in self.ops)

    @property
    def is_random(self) -> bool:  # type: ignore[override]
        return any(op.is_random for op in self.ops)

    @property
    def preserves_identical_views(self) -> bool:  # type: ignore[override]
        return all(op.preserves_identical_views for op in self.ops)

    @property
    def is_identity(self) -> bool:  # type: ignore[override]
        return all(op.is_identity for op in self.ops)

    @property
    def content_fingerprint(self) -> str | None:  # type: ignore[override]
        parts = [op.content_fingerprint for op in self.ops if op.content_fingerprint]
        return ",".join(parts) or None

    def forward(
        self, images: Tensor, *, indices: IndexLike = None, seed: int = 0, stream: int = 0
    ) -> Tensor:
        check_images(images)
        for op in self.ops:
            images = op(images, indices=indices, seed=seed, stream=stream)
        return images

    def matrix(self, image_shape: Sequence[int]) -> Tensor:
        v, h, w = check_image_shape(image_shape)
        for k, op in enumerate(self.ops):
            if not op.is_linear:
                raise ValueError(
                    f"Compose has no matrix: ops[{k}] ({type(op).__name__}) is not linear"
                )
        out = sparse_identity(v * h * w)
        for op in self.ops:
            out = sparse_product(op.matrix((v, h, w)), out)
        return out

    def __len__(self) -> int:
        return len(self.ops)
