"""Ray plans cached on disk (torchstereo.render.plan_cache): the same plan, or a rebuild."""

from __future__ import annotations

import dataclasses
import logging
import os

import pytest
import torch

from torchstereo.render import Renderer, Rig
from torchstereo.render import plan_cache as pc
from torchstereo.render.plan import build_depth_plan, build_plan

RIGS = {
    "rows exact": (dict(n_cameras=2, beta=30.0, size=(6, 5, 7)), "exact", 1),
    "volume exact": (dict(n_cameras=2, beta=20.0, size=6, projection="perspective"), "exact", 1),
    "oblique trilinear": (dict(n_cameras=3, beta=40.0, axis=(1, 1, 0), size=5), "trilinear", 2),
    "rows nearest": (dict(n_cameras=2, beta=10.0, size=(4, 6, 5), pixel_ratio=1.5), "nearest", 3),
}


def _key(rig, interpolation="exact", samples=1, depth=None, kind="rays"):
    return pc.plan_key(
        rig, kind=kind, interpolation=interpolation, samples_per_voxel=samples, depth_indices=depth
    )


def _assert_same_plan(a, b):
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, torch.Tensor):
            assert x.dtype == y.dtype and torch.equal(x, y), field.name
        else:
            assert x == y, field.name


@pytest.fixture
def always_cache(monkeypatch):
    """Every build counts as slow, so every plan is written."""
    monkeypatch.setattr(pc, "MIN_BUILD_SECONDS", 0.0)


@pytest.mark.parametrize("name", RIGS)
def test_a_stored_plan_reads_back_tensor_for_tensor(tmp_path, name):
    kwargs, interpolation, samples = RIGS[name]
    rig = Rig(**kwargs)
    plan = build_plan(rig, interpolation=interpolation, samples_per_voxel=samples)
    key = _key(rig, interpolation, samples)
    path = pc.plan_path(tmp_path, key)
    assert pc.save_plan(path, key, plan)
    _assert_same_plan(pc.load_plan(path, key), plan)


def test_a_depth_plan_reads_back_tensor_for_tensor(tmp_path):
    rig = Rig(n_cameras=2, beta=30.0, size=5)
    depth = torch.arange(5)
    plan = build_depth_plan(rig, depth, interpolation="trilinear")
    key = _key(rig, "trilinear", depth=depth.tolist(), kind="depth")
    path = pc.plan_path(tmp_path, key)
    assert pc.save_plan(path, key, plan)
    _assert_same_plan(pc.load_plan(path, key), plan)


def test_the_second_call_reads_the_file_instead_of_building(tmp_path, always_cache):
    rig = Rig(n_cameras=2, beta=30.0, size=6, projection="perspective")
    builds = []

    def build():
        builds.append(1)
        return build_plan(rig)

    kw = dict(kind="rays", interpolation="exact", samples_per_voxel=1)
    first = pc.cached_plan(build, tmp_path, rig, **kw)
    second = pc.cached_plan(build, tmp_path, rig, **kw)
    assert len(builds) == 1
    assert len(list(tmp_path.iterdir())) == 1
    _assert_same_plan(first, second)
    assert pc.cached_plan(build, None, rig, **kw) is not None and len(builds) == 2


def test_fast_builds_are_not_written(tmp_path, monkeypatch):
    monkeypatch.setattr(pc, "MIN_BUILD_SECONDS", 3600.0)
    rig = Rig(n_cameras=2, beta=30.0, size=6)
    pc.cached_plan(
        lambda: build_plan(rig), tmp_path, rig, kind="rays", interpolation="exact",
        samples_per_voxel=1,
    )  # fmt: skip
    assert list(tmp_path.iterdir()) == []


def test_the_key_changes_with_everything_that_decides_the_plan(monkeypatch):
    base = dict(n_cameras=2, beta=30.0, size=8)
    reference = _key(Rig(**base))
    assert _key(Rig(**base)) == reference
    variants = [
        dict(base, n_cameras=3),
        dict(base, beta=30.000000000000004),
        dict(base, axis=(0, 1, 1e-9)),
        dict(base, projection="perspective"),
        dict(base, projection="perspective", distance=40.0),
        dict(base, projection="perspective", fov=20.0),
        dict(base, pixel_ratio=2.0),
        dict(base, size=(8, 8, 9)),
    ]
    keys = {_key(Rig(**kw)) for kw in variants}
    keys |= {_key(Rig(**base), "nearest"), _key(Rig(**base), "nearest", 2)}
    keys |= {_key(Rig(**base), depth=[3], kind="depth"), _key(Rig(**base), depth=[4], kind="depth")}
    assert reference not in keys and len(keys) == len(variants) + 4
    monkeypatch.setattr(pc, "_source_digest", lambda: "other code")
    assert _key(Rig(**base)) != reference
    monkeypatch.undo()
    monkeypatch.setattr(torch, "__version__", "0.0.0")
    assert _key(Rig(**base)) != reference


def _damage_truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _damage_flip(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


def _damage_garbage(path):
    path.write_bytes(b"not a plan at all")


def _damage_empty(path):
    path.write_bytes(b"")


@pytest.mark.parametrize("damage", [_damage_truncate, _damage_flip, _damage_garbage, _damage_empty])
def test_a_damaged_file_is_reported_and_rebuilt(tmp_path, always_cache, caplog, damage):
    rig = Rig(n_cameras=2, beta=30.0, size=6, projection="perspective")
    kw = dict(kind="rays", interpolation="exact", samples_per_voxel=1)
    expected = pc.cached_plan(lambda: build_plan(rig), tmp_path, rig, **kw)
    (path,) = tmp_path.iterdir()
    damage(path)
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        plan = pc.cached_plan(lambda: build_plan(rig), tmp_path, rig, **kw)
    _assert_same_plan(plan, expected)
    (line,) = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert "ignoring cached ray plan" in line and path.name in line and "\n" not in line
    _assert_same_plan(pc.load_plan(path, _key(rig)), expected)  # the rebuild replaced it


def test_a_file_of_another_geometry_under_this_name_is_refused(tmp_path, caplog):
    rig, other = Rig(n_cameras=2, beta=30.0, size=6), Rig(n_cameras=2, beta=20.0, size=6)
    path = pc.plan_path(tmp_path, _key(rig))
    pc.save_plan(path, _key(other), build_plan(other))
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        assert pc.load_plan(path, _key(rig)) is None
    assert "another geometry" in caplog.text


def test_a_checksummed_file_that_is_not_a_plan_is_refused(tmp_path, caplog):
    from torchstereo.io.checkpoint import save_checkpoint

    rig = Rig(n_cameras=2, beta=30.0, size=6)
    key = _key(rig)
    path = pc.plan_path(tmp_path, key)
    state = pc._plan_state(build_plan(rig))
    state["count"] = state["count"][:-1]
    save_checkpoint(path, state, fingerprint=key)
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        assert pc.load_plan(path, key) is None
    assert "not a ray plan" in caplog.text


def test_an_unwritable_cache_is_reported_once_and_the_run_goes_on(
    tmp_path, always_cache, caplog, monkeypatch
):
    blocker = tmp_path / "a file"
    blocker.write_text("")
    monkeypatch.setattr(pc, "_unwritable", set())
    rig = Rig(n_cameras=2, beta=30.0, size=6)
    kw = dict(kind="rays", interpolation="exact", samples_per_voxel=1)
    with caplog.at_level(logging.WARNING, logger="torchstereo"):
        for _ in range(3):
            _assert_same_plan(
                pc.cached_plan(lambda: build_plan(rig), blocker / "plans", rig, **kw),
                build_plan(rig),
            )
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "going on without" in warnings[0].getMessage()


def test_eviction_removes_the_least_recently_used_first(tmp_path):
    sizes = {"a": 300, "b": 200, "c": 100, "d": 50}
    for age, (name, size) in enumerate(sizes.items()):
        path = tmp_path / f"{name}{pc._SUFFIX}"
        path.write_bytes(b"x" * size)
        os.utime(path, (1000.0 + age, 1000.0 + age))  # a oldest … d newest
    (tmp_path / "other.txt").write_bytes(b"y" * 1000)  # not a plan: never counted or removed
    removed = pc.evict(tmp_path, max_bytes=200)
    assert sorted(p.name for p in removed) == [f"a{pc._SUFFIX}", f"b{pc._SUFFIX}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f"c{pc._SUFFIX}", f"d{pc._SUFFIX}", "other.txt"]
    )
    assert pc.evict(tmp_path, max_bytes=150) == []


def test_reading_a_plan_marks_it_recently_used(tmp_path):
    rig = Rig(n_cameras=2, beta=30.0, size=6)
    key = _key(rig)
    path = pc.plan_path(tmp_path, key)
    pc.save_plan(path, key, build_plan(rig))
    os.utime(path, (1000.0, 1000.0))
    pc.load_plan(path, key)
    assert path.stat().st_mtime > 1000.0 + 3600


@pytest.mark.parametrize("value", ["off", "0", "false", "none", ""])
def test_the_environment_turns_the_cache_off(monkeypatch, value):
    monkeypatch.setenv(pc.ENVIRONMENT, value)
    assert pc.default_cache_dir() is None
    assert pc.resolve_cache_dir(None) is None


def test_the_default_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(pc.ENVIRONMENT, str(tmp_path / "plans"))
    assert pc.resolve_cache_dir(True) == tmp_path / "plans"
    monkeypatch.delenv(pc.ENVIRONMENT)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert pc.default_cache_dir() == tmp_path / "xdg" / "torchstereo" / "plans"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert pc.default_cache_dir() == tmp_path / "home" / ".cache" / "torchstereo" / "plans"


def test_plan_cache_values(tmp_path):
    assert pc.resolve_cache_dir(False) is None
    assert pc.resolve_cache_dir("OFF") is None
    assert pc.resolve_cache_dir(tmp_path) == tmp_path
    assert pc.resolve_cache_dir(str(tmp_path)) == tmp_path
    for bad in (3, 0.5, ["a"]):
        with pytest.raises(ValueError, match="plan_cache must be"):
            pc.resolve_cache_dir(bad)
    with pytest.raises(ValueError, match="plan_cache must be"):
        Renderer(rig=Rig(n_cameras=2, beta=30.0, size=6), plan_cache=7)


@pytest.mark.parametrize(
    "method, kwargs",
    [
        ("mip", dict(beta=30.0, projection="perspective")),
        ("absorption", dict(beta=20.0, axis=(1, 1, 0))),
        ("volume", dict(n_cameras=1)),
        ("mip", dict(beta=30.0)),
    ],
)
def test_a_renderer_from_a_cached_plan_renders_the_same_pixels(
    tmp_path, always_cache, monkeypatch, method, kwargs
):
    rig = Rig(size=(6, 5, 7), **({"n_cameras": 2} | kwargs))
    volumes = torch.rand(3, 6, 5, 7, generator=torch.Generator().manual_seed(1))
    built = Renderer(rig=rig, method=method, plan_cache=False)(volumes)
    Renderer(rig=rig, method=method, plan_cache=tmp_path).build()  # writes the plan
    assert len(list(tmp_path.iterdir())) == 1

    def no_build(*args, **kwargs):
        raise AssertionError("the plan was built again")

    import torchstereo.render.renderer as renderer

    monkeypatch.setattr(renderer, "build_plan", no_build)
    monkeypatch.setattr(renderer, "build_depth_plan", no_build)
    cached = Renderer(rig=rig, method=method, plan_cache=tmp_path)(volumes)
    assert torch.equal(cached, built)
