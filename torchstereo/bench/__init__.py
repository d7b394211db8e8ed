"""Benchmarks: ``python -m torchstereo.bench {volumes,render,stats,e2e,speed-vs-error,peer,gpu}``.

Each benchmark prints its own rates next to a baseline (raw ``torch.randn`` rate, float64
GEMM rate) measured in the same process, so that ratios survive a noisy shared machine.
Reported numbers are medians over repeats. The shared helpers are in ``_common``; the parts of
``speed-vs-error`` are the ``sve_*`` modules.
"""
