"""``python -m torchstereo.bench NAME [options]``: run one benchmark (or ``all``).

Each benchmark measures its rates against a baseline timed in the same process (raw GEMM or
``torch.randn``), so that its ratios hold on a loaded machine. ``NAME --help`` lists the
options of that benchmark; ``all`` passes the same options to every benchmark.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from torchstereo.bench._common import plain

BENCHMARKS = (
    "volumes",
    "render",
    "stats",
    "e2e",
    "overlap",
    "scaling",
    "speed_vs_error",
    "peer",
    "gpu",
    "observe",
    "startup",
)


def summary(name: str) -> str:
    """The benchmark's one-line description: its docstring's first sentence, as plain text."""
    doc = plain(importlib.import_module(f"torchstereo.bench.{name}").__doc__ or "")
    first = doc.strip().split("\n\n", 1)[0].replace("\n", " ")
    return first.split(": ", 1)[-1].split(". ", 1)[0].rstrip(".")


def parser() -> argparse.ArgumentParser:
    """The command line: one subcommand per benchmark, whose options its own parser reads."""
    top = argparse.ArgumentParser(
        prog="python -m torchstereo.bench",
        description=plain(__doc__).split("\n", 1)[1].strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    names = top.add_subparsers(dest="name", metavar="NAME", required=True)
    for name in (*BENCHMARKS, "all"):
        text = "every benchmark (gpu only with a CUDA device)" if name == "all" else summary(name)
        aliases = [name.replace("_", "-")] if "_" in name else []
        names.add_parser(name, aliases=aliases, help=text, add_help=False)
    return top


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        parser().print_help()
        return 0
    if argv[0] not in ("-h", "--help") and argv[0].replace("-", "_") not in (*BENCHMARKS, "all"):
        print(f"unknown benchmark {argv[0]!r}; choose from {', '.join(BENCHMARKS)} or all")
        return 2
    try:  # the name only: the rest are the benchmark's own options, read by its parser
        name = parser().parse_args(argv[:1]).name.replace("-", "_")
    except SystemExit as stop:  # --help
        return int(stop.code or 0)
    names = BENCHMARKS if name == "all" else (name,)
    if name == "all" and not _has_cuda():
        print("gpu: skipped, no CUDA device")
        names = tuple(n for n in names if n != "gpu")
    for bench in names:
        importlib.import_module(f"torchstereo.bench.{bench}").main(argv[1:])
    return 0


def _has_cuda() -> bool:
    import torch

    return torch.cuda.is_available()


if __name__ == "__main__":
    sys.exit(main())
