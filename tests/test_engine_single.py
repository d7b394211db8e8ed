"""One process without Lightning: the same numbers as a Fabric of one, and no Lightning import."""

from __future__ import annotations

import subprocess
import sys

import pytest

from torchstereo import compose
from torchstereo.engine.single import SingleProcess, make_fabric
from torchstereo.runner import run

TINY = ["experiment=stereo_v_white", "size=8", "n_images=200", "batch_size=64", "progress=false",
        "tensorboard=false", "render.beta=20"]  # fmt: skip


def test_one_device_is_a_single_process_and_anything_else_a_fabric():
    single = make_fabric(accelerator="cpu")
    assert isinstance(single, SingleProcess) and single.device.type == "cpu"
    assert single.launch(lambda fabric, x: (fabric.world_size, x), 3) == (1, 3)
    from lightning_fabric import Fabric

    assert isinstance(make_fabric(accelerator="cpu", devices=2, strategy="ddp_spawn"), Fabric)
    assert isinstance(make_fabric(accelerator="cpu", precision="64-true"), Fabric)
    with pytest.raises(ValueError, match="fabric.accelerator must be one of"):
        SingleProcess(accelerator="tpu")  # (make_fabric hands such names to Fabric)


def test_single_process_gives_the_numbers_of_a_fabric_of_one(tmp_path):
    single = run(compose(TINY), output_dir=tmp_path / "single")
    fabric = run(
        compose([*TINY, "fabric._target_=lightning_fabric.Fabric"]), output_dir=tmp_path / "fabric"
    )
    assert single.snr == fabric.snr


def test_a_one_process_run_does_not_import_lightning(tmp_path):
    script = (
        "import sys; from torchstereo import compose, run; "
        f"run(compose({TINY!r}), output_dir={str(tmp_path / 'run')!r}); "
        "print('lightning_fabric' in sys.modules, 'torch._dynamo' in sys.modules)"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-2:] == ["False", "False"]
