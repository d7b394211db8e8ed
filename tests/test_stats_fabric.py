"""Exact distributed merge: two Lightning Fabric CPU processes (gloo) against one process.

The test runs this file as a script in a fresh interpreter (``ddp_spawn`` needs an importable
``__main__``), on a free port and under a timeout, and compares what each rank wrote.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchstereo.stats import CovarianceAccumulator

P = 600  # more than one 512-column panel
SYNC_ROWS = 64  # the workers gather the scatter in blocks of 64 rows (10 blocks)
TIMEOUT_S = 240


def _rank_batches(rank: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(1234 + rank)
    sizes = (17, 40, 5 + 3 * rank)
    return [(128.0 + 32.0 * torch.randn(b, P, generator=g)).to(torch.float32) for b in sizes]


def _accumulate(batches) -> CovarianceAccumulator:
    acc = CovarianceAccumulator(P)
    for x in batches:
        acc.update(x)
    return acc


def _worker(fabric, out_dir: str) -> None:
    from torchstereo.stats import moments

    moments._SYNC_ROWS_FLOATS = SYNC_ROWS * P  # exercise the blocked gather (default: 2**22 values)
    rank = fabric.global_rank
    local = _accumulate(_rank_batches(rank))
    synced = local.sync(fabric)
    torch.save(
        {"local": local.state_dict(), "synced": synced.state_dict(), "world": fabric.world_size},
        Path(out_dir) / f"rank{rank}.pt",
    )


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_fabric_merge_equals_single_process(tmp_path):
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ)
    env.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(_free_port()),
        OMP_NUM_THREADS="1",
        PYTHONPATH=os.pathsep.join([str(root), env.get("PYTHONPATH", "")]),
    )
    proc = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), str(tmp_path)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        output, _ = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        output, _ = proc.communicate()
        pytest.fail(
            f"2-process Fabric run timed out after {TIMEOUT_S} s:\n{output.decode()[-3000:]}"
        )
    assert proc.returncode == 0, output.decode()[-3000:]

    ranks = [torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1)]
    assert [s["world"] for s in ranks] == [2, 2]
    # every rank holds the same merged state ...
    for key in ("mean", "scatter"):
        assert torch.equal(ranks[0]["synced"][key], ranks[1]["synced"][key])
    # ... bitwise equal to merging the rank-local states in rank order in one process ...
    local = [CovarianceAccumulator(P).load_state_dict(s["local"]) for s in ranks]
    merged = local[0].clone().merge(local[1])
    assert ranks[0]["synced"]["n"] == merged.n == 17 + 40 + 5 + 17 + 40 + 8
    synced = CovarianceAccumulator(P).load_state_dict(ranks[0]["synced"])
    assert torch.equal(synced.mean, merged.mean)
    assert torch.equal(ranks[0]["synced"]["scatter"], merged.scatter)
    # ... and equal to one process accumulating all the batches (round-off only)
    single = _accumulate(_rank_batches(0) + _rank_batches(1))
    scale = float(single.scatter.abs().max())
    assert float((ranks[0]["synced"]["scatter"] - single.scatter).abs().max()) <= 1e-12 * scale
    assert float((synced.mean - single.mean).abs().max()) <= 1e-12 * 128
    # and the rank-local states are what the batches give here (nothing lost in transit)
    assert torch.equal(local[1].scatter, _accumulate(_rank_batches(1)).scatter)


if __name__ == "__main__":
    from lightning_fabric import Fabric

    torch.set_num_threads(1)
    fabric = Fabric(accelerator="cpu", devices=2, strategy="ddp_spawn")
    fabric.launch(_worker, sys.argv[1])
