"""The data-source interface: a source of given images names its parts, a simulated background
has none (torchstereo/volumes/base.py). A new source is one class, and the observer, the loop's
class sizes and the decision pass read it by part name alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchstereo import compose
from torchstereo.display import Identity
from torchstereo.engine.loop import class_sizes
from torchstereo.images import PARTS, GivenViews, InDataSignal, UserImages
from torchstereo.images.decision import decision_variables
from torchstereo.observer import Observer
from torchstereo.volumes import WhiteNoise
from torchstereo.volumes.base import Background, Part, has_part

SHAPE = (1, 4, 5)


class ArraysByPart(Background):
    """A new source of given images, in one class: one array per (part, class), served in
    reverse order (so that a part's positions matter)."""

    parts = ("train", "test")

    def __init__(self, arrays: dict[tuple[str, str], np.ndarray]) -> None:
        super().__init__(SHAPE)
        self.arrays = arrays
        self.n_per_stream = max(len(arrays["train", cls]) for cls in ("absent", "present"))

    def part(self, name: str, cls: str) -> Part:
        values = self.arrays[name, cls]
        positions = np.arange(len(values))[::-1]
        return Part(name, cls, positions, lambda at: values[at], shape=SHAPE)

    def mean_value(self) -> float:
        return float(np.mean([v.mean() for v in self.arrays.values()]))


def _arrays(rng) -> dict[tuple[str, str], np.ndarray]:
    counts = {("train", "absent"): 7, ("train", "present"): 6, ("test", "absent"): 5,
              ("test", "present"): 4}  # fmt: skip
    return {key: rng.normal(size=(n, *SHAPE)).astype(np.float32) for key, n in counts.items()}


def _observer(background) -> Observer:
    return Observer(
        name="Given", background=background, signal=InDataSignal().bind(SHAPE),
        renderer=GivenViews(layout="images"), display=Identity(),
    )  # fmt: skip


def test_a_new_source_of_given_images_is_one_class():
    arrays = _arrays(np.random.default_rng(0))
    observer = _observer(ArraysByPart(arrays))
    assert observer.part == "train"
    # image i of a part is item positions[i] of its array: here the reversed array
    got = observer(range(3), seed=0, cls="present").numpy()
    want = arrays["train", "present"][::-1][:3].reshape(3, -1)
    np.testing.assert_array_equal(got, want)
    assert class_sizes(observer, ("absent", "present")) == {"absent": 7, "present": 6}
    # the decision pass scores every image of the test part, in the part's order
    w = torch.linspace(-1, 1, observer.p, dtype=torch.float64)
    t = decision_variables(observer, w, seed=0, batch_size=2)
    for cls in ("absent", "present"):
        direct = arrays["test", cls][::-1].reshape(len(arrays["test", cls]), -1) @ w.numpy()
        np.testing.assert_allclose(t[cls], direct, rtol=1e-6, atol=1e-6)
    assert observer.on_part("test").part == "test"


def test_a_simulated_background_has_no_parts():
    white = WhiteNoise(size=4)
    assert white.parts is None and not has_part(white, "test")
    with pytest.raises(ValueError, match="has no parts"):
        white.part("test", "absent")
    observer = Observer.from_config(compose(["size=8"]))
    assert observer.part is None
    assert class_sizes(observer, ("absent", "present")) == {"absent": None, "present": None}
    with pytest.raises(ValueError, match="no parts"):
        observer.on_part("test")


def test_given_images_are_read_by_part_and_refused_by_stream():
    rng = np.random.default_rng(1)
    absent, present = (rng.normal(size=(20, 4, 5)).astype(np.float32) for _ in range(2))
    images = UserImages(absent=absent, present=present, test_fraction=0.25, seed=2)
    assert images.parts == PARTS and has_part(images, "test")
    for cls, stack in (("absent", absent), ("present", present)):
        train, test = images.part("train", cls), images.part("test", cls)
        assert train.size + test.size == 20 and not set(train.positions) & set(test.positions)
        np.testing.assert_array_equal(
            test.sample(range(test.size)).numpy(), stack[test.positions][:, None]
        )
    with pytest.raises(ValueError, match="by part, not by class stream"):
        images.sample([0], 0, stream=4)
    with pytest.raises(ValueError, match=r"the parts \('train', 'test'\)"):
        images.part("validation", "absent")
    with pytest.raises(ValueError, match=r"beyond the 5 absent images of the test part"):
        images.part("test", "absent").sample([5])
