"""Hostile and careless input files: each case gives the right number or one clear line
naming the file and the reason, and touches no file outside the test's folder.

The checkpoint key lives in the test's own cache folder (``XDG_CACHE_HOME``), never the user's.
"""

from __future__ import annotations

import hashlib
import logging
import stat
from pathlib import Path

import pytest
import torch

from torchstereo import compose, run
from torchstereo.engine.schedule import Schedule
from torchstereo.io import checkpoint, load_checkpoint, save_checkpoint
from torchstereo.io.checkpoint import CHECKPOINT_VERSION, checkpoint_path, key_path

FAST = ["experiment=stereo_v_white", "size=8", "n_images=200", "batch_size=50",
        "checkpoint_every=1", "progress=false", "tensorboard=false", "log_every=0"]  # fmt: skip
STOP_AT = 3  # of the 4 steps of FAST: the checkpoint left behind holds steps 0-2


@pytest.fixture(autouse=True, scope="module")
def _module_cache(tmp_path_factory):
    """The checkpoint key of the module's shared runs in a folder of the test session."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(autouse=True)
def _own_cache(_module_cache, tmp_path, monkeypatch):
    """The checkpoint key of each test in its own folder."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


class _Stop(Exception):
    """Ends a run in the middle, as a kill would (the last checkpoint stays behind)."""


def _steps(monkeypatch, stop_at: int | None = None, at_step=None) -> list[int]:
    """Record the steps a run processes (stop it at ``stop_at``; call ``at_step(step)``)."""
    seen: list[int] = []
    original = Schedule.indices

    def indices(self, step, rank):
        if step == stop_at:
            raise _Stop
        if at_step is not None:
            at_step(step)
        seen.append(step)
        return original(self, step, rank)

    monkeypatch.setattr(Schedule, "indices", indices)
    return seen


def _warnings(caplog, text: str) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "torchstereo" and r.levelno == logging.WARNING and text in r.getMessage()
    ]


def _one_line(error: pytest.ExceptionInfo, path) -> str:
    text = str(error.value)
    assert "\n" not in text and str(path) in text, text
    return text


# ==========================================================================================
# Checkpoints and plans signed with this user's key (torchstereo.io.checkpoint)
# ==========================================================================================


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> float:
    """The SNR of FAST run without interruption."""
    return run(compose(FAST), output_dir=tmp_path_factory.mktemp("reference"))["snr"]


def _interrupted(out: Path, monkeypatch) -> Path:
    """Run FAST into ``out`` and stop it at STOP_AT; the checkpoint it leaves."""
    with monkeypatch.context() as patch:
        _steps(patch, stop_at=STOP_AT)
        with pytest.raises(_Stop):
            run(compose(FAST), output_dir=out)
    return checkpoint_path(out, 0)


def _plain_sha256(version, fingerprint, state) -> str:
    """The checksum anyone can recompute: SHA-256 over the checkpoint's content, no key."""
    h = hashlib.sha256(b"torchstereo-checkpoint\0")
    checkpoint._digest({"version": version, "fingerprint": fingerprint, "state": state}, h)
    return h.hexdigest()


def test_the_key_is_created_once_private_to_the_user(tmp_path):
    path = key_path()
    assert path == tmp_path / "cache" / "torchstereo" / "checkpoint.key"
    save_checkpoint(tmp_path / "a.pt", {"x": 1}, fingerprint="f")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and path.stat().st_size == 32
    key = path.read_bytes()
    save_checkpoint(tmp_path / "b.pt", {"x": 2}, fingerprint="f")
    assert path.read_bytes() == key  # created on first use only
    assert load_checkpoint(tmp_path / "b.pt", fingerprint="f") == {"x": 2}
    assert not [p for p in path.parent.iterdir() if p.name != path.name]  # no temporaries


def test_a_forged_checkpoint_restarts_with_the_right_number(
    tmp_path, monkeypatch, caplog, reference
):
    """The state edited and its checksum recomputed as the format is public: SHA-256 of the
    content. Without a key the forged moments resume (another SNR); with it the run restarts
    from zero with one warning and gives the uninterrupted SNR."""
    path = _interrupted(tmp_path, monkeypatch)
    payload = torch.load(path, weights_only=True)
    present = payload["state"]["accumulators"]["present/run"]
    present["mean"] = present["mean"] * 2  # a stronger signal than the images hold
    payload["checksum"] = _plain_sha256(CHECKPOINT_VERSION, payload["fingerprint"],
                                        payload["state"])  # fmt: skip
    torch.save(payload, path)
    seen = _steps(monkeypatch)
    with caplog.at_level(logging.INFO, logger="torchstereo"):
        result = run(compose(FAST), output_dir=tmp_path)
    assert seen == [0, 1, 2, 3]  # from zero, not from the forged state
    assert result["snr"] == reference
    (line,) = _warnings(caplog, str(path))
    assert "does not verify" in line and "restarts from zero" in line and "\n" not in line


def test_a_checkpoint_of_another_user_restarts(tmp_path, monkeypatch, caplog, reference):
    path = _interrupted(tmp_path / "run", monkeypatch)  # signed with this test's key
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "other-user"))
    seen = _steps(monkeypatch)
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        assert run(compose(FAST), output_dir=tmp_path / "run")["snr"] == reference
    assert seen == [0, 1, 2, 3]
    (line,) = _warnings(caplog, str(path))
    assert "another key" in line and "\n" not in line
    # the control: under the key that wrote it, the same kind of checkpoint resumes
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    path = _interrupted(tmp_path / "again", monkeypatch)
    seen = _steps(monkeypatch)
    assert run(compose(FAST), output_dir=tmp_path / "again")["snr"] == reference
    assert seen == [STOP_AT]


@pytest.mark.parametrize("kind", ["link", "readable", "short"])
def test_a_key_file_that_is_not_private_is_not_used(tmp_path, caplog, kind):
    path = key_path()
    path.parent.mkdir(parents=True)
    if kind == "link":
        target = tmp_path / "elsewhere.key"
        target.write_bytes(b"k" * 32)
        path.symlink_to(target)
    else:
        path.write_bytes(b"k" * (32 if kind == "readable" else 5))
        path.chmod(0o644 if kind == "readable" else 0o600)
    forged = {"x": 1}
    torch.save({"version": CHECKPOINT_VERSION, "fingerprint": "f", "state": forged,
                "checksum": "0" * 64}, tmp_path / "c.pt")  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        save_checkpoint(tmp_path / "own.pt", {"x": 2}, fingerprint="f")
        assert load_checkpoint(tmp_path / "own.pt", fingerprint="f") == {"x": 2}  # this process
    (line,) = _warnings(caplog, "cannot keep the checkpoint key")
    assert "\n" not in line
    if kind == "link":
        assert (tmp_path / "elsewhere.key").read_bytes() == b"k" * 32  # untouched


def test_a_forged_cached_plan_is_rebuilt(tmp_path, monkeypatch, caplog):
    from torchstereo.render import plan_cache
    from torchstereo.render.plan import build_plan
    from torchstereo.render.rig import Rig

    rig = Rig(n_cameras=2, beta=30.0, size=6, projection="perspective")
    built = []

    def build():
        built.append(1)
        return build_plan(rig)

    monkeypatch.setattr(plan_cache, "MIN_BUILD_SECONDS", 0.0)
    folder = tmp_path / "plans"
    args = dict(kind="rays", interpolation="exact", samples_per_voxel=1)
    good = plan_cache.cached_plan(build, folder, rig, **args)
    (path,) = folder.glob("*.plan.pt")
    payload = torch.load(path, weights_only=True)
    payload["state"]["length"] = payload["state"]["length"] * 0.5  # half the path lengths
    payload["checksum"] = _plain_sha256(CHECKPOINT_VERSION, payload["fingerprint"],
                                        payload["state"])  # fmt: skip
    torch.save(payload, path)
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        again = plan_cache.cached_plan(build, folder, rig, **args)
    assert len(built) == 2  # rebuilt, not read back
    assert torch.equal(again.length, good.length)
    (line,) = _warnings(caplog, str(path))
    assert "does not verify" in line
