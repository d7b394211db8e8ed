"""Ray plans kept on disk across runs, keyed by geometry.

A plan (:mod:`torchstereo.render.plan`) depends only on the rig and the sampling, never on the
volumes, so every run of a sweep over seeds, image counts, signals or displays rebuilds the same
one. Most build in milliseconds; a large perspective or oblique rig takes about a second
(128³). :func:`cached_plan` builds such a plan once and reads it back in later runs:

- **Where.** ``$TORCHSTEREO_PLAN_CACHE`` when set (a folder, or ``off``/``0``/``false`` for no
  cache), else ``$XDG_CACHE_HOME/torchstereo/plans`` (``~/.cache`` when unset).
  ``render.plan_cache`` in the configs (``Renderer(plan_cache=...)``) overrides both.
- **What.** Only plans whose build took at least :data:`MIN_BUILD_SECONDS`: a faster one would
  save less than that per run, for a file per geometry (the paper's 32³ rig builds in a few
  milliseconds and is never written). Constructing a renderer from a cached plan is 3–14 times
  faster than building it (``python -m torchstereo.bench render --plans``). The folder is kept
  under :data:`MAX_CACHE_BYTES` by removing the files used least recently.
- **Key.** The SHA-256 of the rig's parameters, the plan kind (rays or depth slices), the
  interpolation, samples per voxel, the depth indices, the torch version, the cache format and
  the source of the modules that compute plans (``rig.py``, ``plan.py``, ``traversal.py``). A
  plan computed by other code is never read back as this code's.
- **Trust.** A file is a checksummed checkpoint (:mod:`torchstereo.io.checkpoint`: plain data,
  ``weights_only`` load, HMAC-SHA-256 of the content under this user's checkpoint key) written
  atomically; it must also hold the full key and a consistent plan. A file that fails any check
  (a forged or altered file, one written by another user into a shared cache folder) is
  reported in one warning and rebuilt; a cache that cannot be written (read-only, full disk)
  is reported once and the run goes on without it. A cached plan is equal, tensor for tensor,
  to the one the build gives.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from torch import Tensor

from torchstereo.io.checkpoint import DamagedCheckpoint, read_verified, save_checkpoint
from torchstereo.render.plan import RayPlan
from torchstereo.render.rig import Rig

log = logging.getLogger("torchstereo")

#: Bumped whenever the stored layout of a plan changes.
CACHE_FORMAT = 1
#: Plans that build faster than this (seconds) are not written (module docstring).
MIN_BUILD_SECONDS = 0.1
#: Largest total size of the cache folder (bytes); the least recently used files go first.
MAX_CACHE_BYTES = 2 << 30
ENVIRONMENT = "TORCHSTEREO_PLAN_CACHE"
_OFF = ("", "0", "off", "false", "no", "none")
# The modules whose code decides a plan's content.
_SOURCES = ("rig.py", "plan.py", "traversal.py")
_SUFFIX = ".plan.pt"
_unwritable: set[Path] = set()  # folders already reported as unwritable in this process


def default_cache_dir() -> Path | None:
    """The plan cache folder of this user (module docstring), or None when it is turned off."""
    value = os.environ.get(ENVIRONMENT)
    if value is not None:
        return None if value.strip().lower() in _OFF else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "torchstereo" / "plans"


def resolve_cache_dir(plan_cache: str | os.PathLike | bool | None) -> Path | None:
    """The folder that ``plan_cache`` (``Renderer(plan_cache=...)``) names: None or True →
    :func:`default_cache_dir`; False or ``"off"`` → no cache; otherwise that folder.

    Raises:
        ValueError: for anything else (a number, a list).
    """
    if plan_cache is None or plan_cache is True:
        return default_cache_dir()
    if plan_cache is False:
        return None
    if isinstance(plan_cache, (str, os.PathLike)):
        text = os.fspath(plan_cache)
        if text.strip().lower() in _OFF:
            return None
        return Path(text).expanduser()
    raise ValueError(
        "plan_cache must be a folder, true/null (the user's cache folder) or false/'off' "
        f"(no cache), got {plan_cache!r}"
    )


@functools.cache
def _source_digest() -> str:
    h = hashlib.sha256()
    for name in _SOURCES:
        h.update(name.encode() + b"\0" + (Path(__file__).parent / name).read_bytes())
    return h.hexdigest()


def plan_key(
    rig: Rig,
    *,
    kind: str,
    interpolation: str,
    samples_per_voxel: int,
    depth_indices: Sequence[int] | None,
) -> str:
    """The canonical description (JSON text) of the plan a build with these arguments gives."""
    return json.dumps(
        {
            "format": CACHE_FORMAT,
            "kind": kind,
            "rig": {
                "n_cameras": rig.n_cameras,
                "beta": rig.beta.hex(),
                "axis": [float(a).hex() for a in rig.axis],
                "projection": rig.projection,
                "pixel_ratio": rig.pixel_ratio.hex(),
                "volume_shape": list(rig.volume_shape),
                "distance": None if rig.distance is None else rig.distance.hex(),
                "fov": None if rig.fov is None else rig.fov.hex(),
            },
            "interpolation": interpolation,
            "samples_per_voxel": int(samples_per_voxel),
            "depth_indices": None if depth_indices is None else [int(k) for k in depth_indices],
            "torch": torch.__version__,
            "source": _source_digest(),
        },
        sort_keys=True,
    )


def plan_path(folder: Path, key: str) -> Path:
    """The file of the plan described by ``key`` in the cache ``folder``."""
    return folder / (hashlib.sha256(key.encode()).hexdigest()[:32] + _SUFFIX)


_TENSORS = ("index", "length", "count", "camera_map", "row_index", "row_weight", "row_valid")


def _plan_state(plan: RayPlan) -> dict:
    """The plan as plain data, smaller: int32 indices where they fit, no all-ones weights."""
    state: dict = {name: getattr(plan, name) for name in _TENSORS}
    if plan.index.numel() and int(plan.index.max()) < 2**31 and int(plan.index.min()) >= 0:
        state["index"] = plan.index.to(torch.int32)
    ones = bool((plan.weight == 1).all())
    state["weight"] = None if ones else plan.weight
    state["mode"] = plan.mode
    state["volume_shape"] = list(plan.volume_shape)
    state["image_shape"] = list(plan.image_shape)
    return state


def _state_plan(state: dict) -> RayPlan:
    """The :class:`RayPlan` of :func:`_plan_state`'s output; raises
    :class:`DamagedCheckpoint` when its parts do not fit together."""
    try:
        index = state["index"].to(torch.long)
        weight = state["weight"]
        if weight is None:
            weight = torch.ones(index.shape, dtype=torch.float64)
        plan = RayPlan(
            mode=state["mode"],
            index=index,
            weight=weight,
            length=state["length"],
            count=state["count"],
            camera_map=state["camera_map"],
            row_index=state["row_index"],
            row_weight=state["row_weight"],
            row_valid=state["row_valid"],
            volume_shape=tuple(state["volume_shape"]),
            image_shape=tuple(state["image_shape"]),
        )
        n_rays, n_samples = plan.length.shape
        consistent = (
            plan.index.shape[:2] == (n_rays, n_samples)
            and plan.weight.shape == plan.index.shape
            and plan.count.shape == (n_rays,)
            and plan.length.dtype == torch.float64
        )
    except (KeyError, AttributeError, TypeError, ValueError, RuntimeError) as err:
        raise DamagedCheckpoint(f"not a ray plan ({type(err).__name__}: {err})") from err
    if not consistent:
        raise DamagedCheckpoint("not a ray plan (its tensors' shapes do not fit together)")
    return plan


def load_plan(path: Path, key: str) -> RayPlan | None:
    """The plan stored in ``path`` for ``key``, or None when there is none or it is damaged
    or holds another key (reported in one warning)."""
    if not path.is_file():
        return None
    try:
        payload = read_verified(path)
        if payload["fingerprint"] != key:
            raise DamagedCheckpoint("it holds the plan of another geometry")
        plan = _state_plan(payload["state"])
    except (DamagedCheckpoint, OSError) as err:
        log.warning("ignoring cached ray plan %s (%s); building it again", path, err)
        return None
    try:
        os.utime(path)  # most recently used: evicted last
    except OSError:
        pass  # a read-only cache is still a cache
    return plan


def save_plan(path: Path, key: str, plan: RayPlan) -> bool:
    """Write ``plan`` for ``key`` to ``path`` atomically; False (reported once per folder)
    when the cache cannot be written."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(path, _plan_state(plan), fingerprint=key)
    except OSError as err:
        if path.parent not in _unwritable:
            _unwritable.add(path.parent)
            log.warning("cannot write the ray plan cache in %s (%s); going on without", path, err)
        return False
    return True


def evict(folder: Path, max_bytes: int = MAX_CACHE_BYTES) -> list[Path]:
    """Remove the least recently used plan files of ``folder`` until the rest fit in
    ``max_bytes``. Returns the files removed."""
    files = []
    try:
        for entry in os.scandir(folder):
            if entry.name.endswith(_SUFFIX) and entry.is_file():
                stat = entry.stat()
                files.append((stat.st_mtime, stat.st_size, Path(entry.path)))
    except OSError:  # another process is evicting too: leave it to that one
        return []
    files.sort()
    total = sum(size for _, size, _ in files)
    removed = []
    for _, size, path in files:
        if total <= max_bytes:
            break
        try:
            path.unlink()
        except OSError:
            continue
        total -= size
        removed.append(path)
    return removed


def cached_plan(
    build: Callable[[], RayPlan],
    folder: Path | None,
    rig: Rig,
    *,
    kind: str,
    interpolation: str,
    samples_per_voxel: int,
    depth_indices: Tensor | None = None,
) -> RayPlan:
    """``build()``'s plan, read from the cache ``folder`` when it holds it; otherwise built and,
    when the build took at least :data:`MIN_BUILD_SECONDS`, written there. ``folder=None``
    only builds."""
    if folder is None:
        return build()
    key = plan_key(
        rig,
        kind=kind,
        interpolation=interpolation,
        samples_per_voxel=samples_per_voxel,
        depth_indices=None if depth_indices is None else depth_indices.tolist(),
    )
    path = plan_path(folder, key)
    plan = load_plan(path, key)
    if plan is not None:
        return plan
    start = time.perf_counter()
    plan = build()
    if time.perf_counter() - start >= MIN_BUILD_SECONDS and save_plan(path, key, plan):
        evict(folder)
    return plan
