"""Gaussian signals: the 3D spot embedded in the voxels, the 2D spot of the paper's validation."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchstereo._validate import as_center, as_real, as_size

__all__ = ["Gaussian2D", "Gaussian3D", "GivenSignal"]


def _gaussian(
    dims: tuple[int, ...],
    center: tuple[float, ...],
    variance: float,
    amplitude: float,
    device,
) -> torch.Tensor:
    """``a·exp(-|k - c|²/(2v))`` sampled at voxel-index points ``k``, separable, float32."""
    volume = None
    for axis, (n, c) in enumerate(zip(dims, center, strict=True)):
        index = torch.arange(n, dtype=torch.float64, device=device)
        factor = torch.exp(-((index - c) ** 2) / (2 * variance))
        shape = [1] * len(dims)
        shape[axis] = n
        factor = factor.reshape(shape)
        volume = factor if volume is None else volume * factor
    return (amplitude * volume).to(torch.float32)


class Gaussian3D:
    """3D Gaussian spot ``s(r) = a·exp(-|r - c|²/(2v))`` sampled at the voxel centres.

    The signal of the paper's volume experiments (Zafar, Yesha & Badano 2014, section 3.2:
    variance 3 for MIP, embedded at the centre of the cube); the amplitude is in data units
    (use :func:`~torchstereo.volumes.display_to_data` for the paper's a′). Its integral is
    ``a·(2πv)^(3/2)``, which the voxel sum matches when the spot is well inside the cube.

    The centre is given in voxel-index units ``(z, y, x)``: voxel ``(k, j, i)`` is the point
    ``(k, j, i)``; sub-voxel centres are allowed. The default is the cube centre
    ``((D-1)/2, (H-1)/2, (W-1)/2)`` (the world origin, on the stereo rotation axis), which
    lies between voxels for an even side, so the largest voxel value is then
    ``a·exp(-3/(8v))`` rather than ``a``.

    Args:
        size: cube side or ``(D, H, W)``, voxels.
        variance: ``v``, voxels² (> 0).
        amplitude: ``a``, data units.
        center: ``(z, y, x)`` in voxel-index units, or ``None`` for the cube centre.

    Example:
        >>> spot = Gaussian3D(size=9, variance=3.0, amplitude=2.0)
        >>> spot.volume().shape, float(spot.volume()[4, 4, 4])
        (torch.Size([9, 9, 9]), 2.0)
    """

    def __init__(
        self,
        *,
        size: int | Sequence[int] = 32,
        variance: float = 3.0,
        amplitude: float = 1.0,
        center: Sequence[float] | None = None,
    ) -> None:
        self.shape = as_size(size)
        self.variance = as_real("variance", variance, positive=True)
        self.amplitude = as_real("amplitude", amplitude)
        self.center = as_center(center, self.shape)

    def volume(self, *, device: torch.device | str | None = None) -> torch.Tensor:
        """The signal, float32 ``(D, H, W)`` on ``device``."""
        return _gaussian(self.shape, self.center, self.variance, self.amplitude, device)

    def integral(self) -> float:
        """``a·(2πv)^(3/2)``, the integral over all space."""
        return self.amplitude * (2 * torch.pi * self.variance) ** 1.5

    def __repr__(self) -> str:
        return (
            f"Gaussian3D(size={self.shape}, variance={self.variance}, "
            f"amplitude={self.amplitude}, center={self.center})"
        )


class Gaussian2D:
    """2D Gaussian spot ``s(r) = a·exp(-|r - c|²/(2v))`` on an image grid.

    The signal of the paper's 2D validation (Ideal2D_T / Ideal2D_E and Stereo_2D, section 3.1:
    "a 2 dimensional Gaussian spot with variance set to 4"), added to each rendered view.
    Same conventions as :class:`Gaussian3D`: index-unit centre ``(y, x)``, image centre by
    default, amplitude in data units, integral ``a·2πv``.

    Args:
        size: image side or ``(H, W)``, pixels.
        variance: ``v``, pixels² (> 0).
        amplitude: ``a``, data units.
        center: ``(y, x)`` in pixel-index units, or ``None`` for the image centre.

    Example:
        >>> Gaussian2D(size=(32, 64)).image().shape
        torch.Size([32, 64])
    """

    def __init__(
        self,
        *,
        size: int | Sequence[int] = 32,
        variance: float = 4.0,
        amplitude: float = 1.0,
        center: Sequence[float] | None = None,
    ) -> None:
        self.shape = as_size(size, ndim=2)
        self.variance = as_real("variance", variance, positive=True)
        self.amplitude = as_real("amplitude", amplitude)
        self.center = as_center(center, self.shape)

    def image(self, *, device: torch.device | str | None = None) -> torch.Tensor:
        """The signal, float32 ``(H, W)`` on ``device``."""
        return _gaussian(self.shape, self.center, self.variance, self.amplitude, device)

    def integral(self) -> float:
        """``a·2πv``, the integral over the plane."""
        return self.amplitude * 2 * torch.pi * self.variance

    def __repr__(self) -> str:
        return (
            f"Gaussian2D(size={self.shape}, variance={self.variance}, "
            f"amplitude={self.amplitude}, center={self.center})"
        )


class GivenSignal:
    """A signal given as values: a volume ``(D, H, W)`` added before S, or an image
    ``(H′, W′)`` added to every view (the :class:`~torchstereo.stages.SignalStage` of a lesion
    model that is not a Gaussian).

    Example:
        >>> import torch
        >>> s = GivenSignal(torch.ones(4, 4, 4))
        >>> s.space, tuple(s.volume().shape)
        ('volume', (4, 4, 4))
    """

    added = True  # the chain adds s to the signal-present class
    known = True

    def __init__(self, values: torch.Tensor) -> None:
        values = torch.as_tensor(values, dtype=torch.float32)
        if values.ndim not in (2, 3) or not bool(torch.isfinite(values).all()):
            raise ValueError(
                "values must be a finite (D, H, W) volume or (H', W') image, got shape "
                f"{tuple(values.shape)}"
            )
        self.values = values.detach().clone()

    @property
    def content_fingerprint(self) -> str:
        """SHA-256 of the values: given as data, they are part of a run's identity."""
        import hashlib

        array = self.values.contiguous().numpy()
        return hashlib.sha256(str(array.shape).encode() + array.tobytes()).hexdigest()

    @property
    def space(self) -> str:
        return "volume" if self.values.ndim == 3 else "image"

    @property
    def amplitude(self) -> float:
        """Largest absolute value (data units)."""
        return float(self.values.abs().max())

    def volume(self, *, device=None) -> torch.Tensor:
        if self.space != "volume":
            raise ValueError("this signal is an image, added to the views after S")
        return self.values.to(device)

    def image(self, shape: tuple[int, int], *, device=None) -> torch.Tensor:
        if self.space != "image" or tuple(shape) != tuple(self.values.shape):
            raise ValueError(f"this signal is a {tuple(self.values.shape)} {self.space}")
        return self.values.to(device)
