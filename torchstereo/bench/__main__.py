"""``python -m torchstereo.bench NAME [options]``: run one benchmark (or ``all``)."""

from __future__ import annotations

import importlib
import sys

from torchstereo.bench._common import plain

BENCHMARKS = ("volumes", "render", "stats", "e2e", "speed_vs_error", "peer", "gpu")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(plain(__doc__))
        print("benchmarks:", ", ".join(BENCHMARKS + ("all",)))
        print("NAME --help lists the options of that benchmark.")
        return 0
    name, rest = argv[0], argv[1:]
    names = BENCHMARKS if name == "all" else (name.replace("-", "_"),)
    if name == "all" and not _has_cuda():
        print("gpu: skipped, no CUDA device")
        names = tuple(n for n in names if n != "gpu")
    for bench in names:
        if bench not in BENCHMARKS:
            print(f"unknown benchmark {name!r}; choose from {', '.join(BENCHMARKS)} or all")
            return 2
        importlib.import_module(f"torchstereo.bench.{bench}").main(rest)
    return 0


def _has_cuda() -> bool:
    import torch

    return torch.cuda.is_available()


if __name__ == "__main__":
    sys.exit(main())
