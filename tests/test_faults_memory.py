"""Images given in memory that change during a run (issue 25, item 5, for arrays).

An array that maps a file (``np.memmap``, ``np.load(..., mmap_mode=...)``, a view of one) can be
edited by another process while the run reads it: its values are hashed before the moments and
again before anything is written, and a change gives one line and no number. The edit is made
through a second map of the same file after the moments and the decision variables are taken,
as another process would make it. The test images of a given split are checked like the
training images.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from torchstereo.config import ConfigError
from torchstereo.images import decision, observe
from torchstereo.images import stacks as stacks_module

SHAPE = (8, 8)


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    """The checkpoint key of each run in the test's own folder, never the user's."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


def _classes(seed: int, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    absent = rng.normal(size=(n, *SHAPE)).astype(np.float32)
    present = (rng.normal(size=(n, *SHAPE)) + 0.3).astype(np.float32)
    return absent, present


def _mapped(path, values: np.ndarray) -> np.memmap:
    np.save(path, values)
    return np.load(path, mmap_mode="r")


def _edit_after_decisions(monkeypatch, edit) -> list[int]:
    """Call ``edit()`` once the decision variables are taken: after the moments, before the
    results are checked and written. Returns the list of calls made."""
    original, calls = decision.decision_variables, []

    def then_edit(*args, **kwargs):
        out = original(*args, **kwargs)
        edit()
        calls.append(1)
        return out

    monkeypatch.setattr(decision, "decision_variables", then_edit)
    return calls


def _add_through_a_second_map(path, value: float = 1.0) -> None:
    other = np.load(path, mmap_mode="r+")
    other[0] += value
    other.flush()
    del other


def _one_line(error: pytest.ExceptionInfo) -> str:
    text = str(error.value)
    assert "\n" not in text
    return text


def test_an_unchanged_memmap_gives_the_number_of_the_same_values_in_memory(tmp_path):
    # the control: a mapped array that nobody edits is read as the array it maps
    absent, present = _classes(1)
    mapped = _mapped(tmp_path / "absent.npy", absent)
    got = observe(mapped[:], present, seed=2)
    want = observe(absent.copy(), present, seed=2)
    assert got.snr["snr"] == want.snr["snr"] and got.auc == want.auc


def test_a_memmap_edited_during_observe_gives_one_line_and_no_number(tmp_path, monkeypatch):
    absent, present = _classes(2)
    path = tmp_path / "absent.npy"
    mapped = _mapped(path, absent)
    calls = _edit_after_decisions(monkeypatch, lambda: _add_through_a_second_map(path))
    with pytest.raises(ConfigError) as error:
        observe(mapped, present)
    line = _one_line(error)
    assert calls == [1], "the edit was not made during the run"
    assert str(path) in line and "changed during the run" in line and "nothing was written" in line


def test_a_view_of_a_memmap_is_checked_like_the_memmap(tmp_path, monkeypatch):
    # np.asarray of a memmap and a slice of it are plain ndarrays whose .base is the map
    absent, present = _classes(3)
    path = tmp_path / "present.npy"
    mapped = _mapped(path, present)
    _edit_after_decisions(monkeypatch, lambda: _add_through_a_second_map(path, -0.5))
    with pytest.raises(ConfigError, match="changed during the run"):
        observe(absent, np.asarray(mapped)[:150])


def test_a_memmap_edited_during_a_run_writes_no_results_file(tmp_path, monkeypatch):
    # observe(output_dir=...) is run(cfg) with the run folder of the command line
    absent, present = _classes(4)
    path = tmp_path / "absent.npy"
    mapped = _mapped(path, absent)
    calls = _edit_after_decisions(monkeypatch, lambda: _add_through_a_second_map(path))
    out = tmp_path / "run"
    with pytest.raises(ConfigError) as error:
        observe(mapped, present, output_dir=out)
    line = _one_line(error)
    assert calls == [1] and str(path) in line and "changed during the run" in line
    assert not (out / "results.h5").exists()


def test_a_memmap_cut_shorter_during_the_run_is_one_line_not_a_crash(tmp_path, monkeypatch):
    # touching the lost pages of a truncated map would kill the process (SIGBUS): the file's
    # size is checked before its values are hashed again
    absent, present = _classes(5)
    path = tmp_path / "absent.npy"
    mapped = _mapped(path, absent)
    size = os.stat(path).st_size
    _edit_after_decisions(monkeypatch, lambda: os.truncate(path, size // 2))
    with pytest.raises(ConfigError) as error:
        observe(mapped, present)
    line = _one_line(error)
    assert str(path) in line and "can no longer be read" in line


@pytest.mark.parametrize("mapped_class", [0, 1])
def test_a_test_image_file_edited_during_the_run_is_refused(tmp_path, monkeypatch, mapped_class):
    # the test images of a given split (files) are fingerprinted and checked like the others
    absent, present = _classes(6)
    test = _classes(7, n=80)
    names = [tmp_path / f"{name}.npy" for name in ("a", "p", "ta", "tp")]
    for name, values in zip(names, (absent, present, *test)):
        np.save(name, values)
    edited = names[2 + mapped_class]

    def rewrite() -> None:
        values = np.load(edited)
        values[0] += 1.0
        np.save(edited, values)

    _edit_after_decisions(monkeypatch, rewrite)
    with pytest.raises(ConfigError) as error:
        observe(str(names[0]), str(names[1]), test=(str(names[2]), str(names[3])))
    assert str(edited) in _one_line(error) and "changed during the run" in str(error.value)


def test_a_mapped_test_set_edited_during_the_run_is_refused(tmp_path, monkeypatch):
    absent, present = _classes(8)
    test_absent, test_present = _classes(9, n=80)
    path = tmp_path / "test_present.npy"
    mapped = _mapped(path, test_present)
    _edit_after_decisions(monkeypatch, lambda: _add_through_a_second_map(path))
    with pytest.raises(ConfigError, match="changed during the run"):
        observe(absent, present, test=(test_absent, mapped))


def test_a_plain_array_is_not_hashed_in_memory(monkeypatch):
    # only mapped arrays pay for the second hash: a plain array is hashed by no pass of
    # observe() without a run folder (the cost would be that of the observer itself)
    hashed = []
    original = stacks_module._ArraySource.fingerprint

    def counted(self):
        hashed.append(1)
        return original(self)

    monkeypatch.setattr(stacks_module._ArraySource, "fingerprint", counted)
    absent, present = _classes(10)
    result = observe(absent, present)
    assert hashed == [] and np.isfinite(result.snr["snr"])


def test_a_torch_tensor_over_a_memmap_is_checked_like_the_memmap(tmp_path, monkeypatch):
    # torch.from_numpy keeps the bytes of the map but not the .base chain: the file is found
    # from the address of the bytes (the process's table of mapped regions)
    torch = pytest.importorskip("torch")
    if not os.path.exists("/proc/self/maps"):
        pytest.skip("no table of mapped regions on this platform")
    absent, present = _classes(11)
    path = tmp_path / "absent.npy"
    mapped = _mapped(path, absent)
    region = stacks_module._mapped_region(np.asarray(mapped))
    assert region is not None and os.path.samefile(region.filename, path)
    assert region.offset == mapped.offset and region.nbytes == mapped.nbytes
    assert stacks_module._mapped_region(absent.copy()) is None  # anonymous memory
    tensor = torch.from_numpy(np.array(mapped, copy=False))
    calls = _edit_after_decisions(monkeypatch, lambda: _add_through_a_second_map(path))
    with pytest.raises(ConfigError) as error:
        observe(tensor, present)
    assert calls == [1] and "changed during the run" in _one_line(error)
