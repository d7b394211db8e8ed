"""torchstereo: computational stereoscopic model observers in PyTorch.

Implements the framework of Zafar, Yesha & Badano, "Computational observers and
visualization methods for stereoscopic medical imaging", Opt. Express 22:22246 (2014):
voxel backgrounds and signals (``torchstereo.volumes``), the visualization operator S
(``torchstereo.render``), the display operator T (``torchstereo.display``), streaming
moments and Hotelling SNR estimators with exact intervals, and intervals valid for non-Gaussian
images (``torchstereo.stats``).
"""

from torchstereo.version import __version__ as __version__

#: What ``from torchstereo import ...`` offers; each loads its module on first use, so that
#: ``import torchstereo`` (and the command line's ``--help``) does not load torch.
__all__ = ["Observer", "compare", "compose", "observe", "observe_locations", "run"]


def __getattr__(name: str):
    # ``from torchstereo import run, compose`` without importing torch-heavy modules up front.
    if name == "Observer":
        from torchstereo.observer import Observer

        return Observer
    if name == "run":
        import importlib

        return importlib.import_module("torchstereo.runner").run
    if name == "observe":
        from torchstereo.images import observe

        return observe
    if name in ("compare", "observe_locations"):
        import torchstereo.images as images

        return getattr(images, name)
    if name == "compose":
        from torchstereo.config import compose

        return compose
    raise AttributeError(f"module 'torchstereo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
