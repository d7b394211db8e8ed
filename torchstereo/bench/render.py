"""``python -m torchstereo.bench render``: views per second of S for every method × backend ×
interpolation, with each one's pixel error against the exact traversal.

Defaults: 32³ white-noise volumes → 32² views, β = 30°, batches of 256, median of 5 repeats.
Rates are printed next to the raw ``torch.randn`` rate and, per method, as a ratio
(``× grid_tri``) to the trilinear ``grid_sample`` path with 2 samples per voxel (1 for
``slice``/``volume``) measured in the same process, with repeats interleaved across
configurations, so the ratios survive a noisy shared machine. Errors are the maximum and mean
absolute pixel differences from the exact traversal (``plan``/``exact``, the plan's own gather)
on 16 volumes. Exact MIP and MinIP are timed with each of ``mip_taps``: the plan's gather (the
reference), the per-volume table with one tap per voxel, with one tap per z-slab, and
``auto`` (the default); ``path`` names the gather each renderer uses. The run loop renders with
one thread: pass ``--threads 1`` for its rates. ``--device cuda`` runs the same on a GPU
(timings synchronised).

``--stages`` prints where exact MIP's time goes on the table paths (``voxels``, ``slabs``): each
step of one chunk of the renderer's own size, per volume, medians of ``--repeats``.

``--compiled`` also times exact MIP with the gather and the maximum fused by ``torch.compile``
(:mod:`torchstereo.bench._compiled`, both formulations), interleaved with the default taps and
the baseline, and checks its pixels against the plan; where ``torch.compile`` cannot build a
kernel it prints ``NOT MEASURED`` and the reason.

``--plans`` times only the construction of exact renderers of the rig, each method of
``--methods``: building its plan (``plan_cache=False``) against reading it back from the plan
cache (:mod:`torchstereo.render.plan_cache`, a temporary folder, every plan written), medians of
``--repeats`` interleaved, with the file's size. This decides which plans are worth a file
(``MIN_BUILD_SECONDS``).
"""

from __future__ import annotations

import argparse

import torch

from torchstereo.bench._common import (
    header,
    interleaved_medians,
    median_seconds,
    plain,
    randn_rate,
)
from torchstereo.render import METHODS, RENDERING_METHODS, Renderer, Rig

# (backend, interpolation, samples per voxel, mip_taps); slice/volume read one point per pixel,
# so k = 1; mip_taps other than "plan" only for exact MIP/MinIP (others ignore it).
EXACT = ("plan", "exact", 1, "plan")
CONFIGS = (
    EXACT,
    ("plan", "exact", 1, "voxels"),
    ("plan", "exact", 1, "slabs"),
    ("plan", "exact", 1, "auto"),
    ("plan", "nearest", 1, "plan"),
    ("plan", "nearest", 2, "plan"),
    ("plan", "trilinear", 1, "plan"),
    ("plan", "trilinear", 2, "plan"),
    ("grid_sample", "nearest", 1, "plan"),
    ("grid_sample", "nearest", 2, "plan"),
    ("grid_sample", "trilinear", 1, "plan"),
    ("grid_sample", "trilinear", 2, "plan"),
)
BASELINE = ("grid_sample", "trilinear", 2, "plan")
#: Exact MIP with the default taps against the trilinear grid_sample baseline (issue #16).
TARGET_RATIO = 45.0


def _configs(method: str) -> list[tuple[str, str, int, str]]:
    if method in ("slice", "volume"):
        return [c for c in CONFIGS if c[2] == 1 and c[3] == "plan"]
    if RENDERING_METHODS[method].extremum is None:
        return [c for c in CONFIGS if c[3] == "plan"]
    return list(CONFIGS)


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m torchstereo.bench render", description=plain(__doc__)
    )
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--size", type=int, default=32, help="cube edge in voxels (default 32)")
    p.add_argument("--beta", type=float, default=30.0, help="stereo angle in degrees")
    p.add_argument("--batch", type=int, default=256, help="volumes per call (default 256)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats (median reported)")
    p.add_argument(
        "--min-seconds", type=float, default=0.2, help="shortest timing window of a repeat"
    )
    p.add_argument("--alpha", type=float, default=0.1, help="opacity of absorption")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (CPU)")
    p.add_argument("--axis", type=float, nargs=3, default=(0.0, 1.0, 0.0), help="Ω4 (x y z)")
    p.add_argument("--projection", default="orthographic", choices=("orthographic", "perspective"))
    p.add_argument(
        "--stages", action="store_true", help="also time each step of exact MIP's table paths"
    )
    p.add_argument(
        "--plans",
        action="store_true",
        help="only time renderer construction: plan built against plan read from the cache",
    )
    p.add_argument(
        "--compiled",
        action="store_true",
        help="also time exact MIP fused by torch.compile (CPU; needs a C++ compiler)",
    )
    return p.parse_args(argv)


def main(argv: list[str]) -> None:
    args = _parse(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA requested but torch.cuda.is_available() is False: nothing measured.")
        return
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.plans:
        _plan_cache_times(args)
        return
    header(f"render: {args.size}³ → views, β = {args.beta:g}°, batch {args.batch}, {device}")
    print(f"baseline torch.randn: {randn_rate(args.size**3, args.batch):,.0f} volumes/s (CPU)")
    gen = torch.Generator().manual_seed(0)
    volumes = torch.randn(args.batch, args.size, args.size, args.size, generator=gen).to(device)
    check = volumes[:16]
    rig = Rig(
        n_cameras=2, beta=args.beta, axis=args.axis, projection=args.projection, size=args.size
    )
    print(rig)

    def call(r: Renderer) -> None:
        r(volumes)
        if device.type == "cuda":
            torch.cuda.synchronize()

    summary = {}
    print(
        f"{'method':<11}{'backend':<12}{'interp':<10}{'k':>2}  {'taps':<7}{'path':<12}"
        f"{'views/s':>12}{'× grid_tri':>12}{'max err':>10}{'mean err':>10}"
    )
    for method in args.methods:
        configs = _configs(method)
        renderers = [
            Renderer(
                rig=rig,
                method=method,
                alpha=args.alpha,
                backend=backend,
                interpolation=interpolation,
                samples_per_voxel=k,
                mip_taps=taps,
            ).to(device)
            for backend, interpolation, k, taps in configs
        ]
        exact = renderers[0](check)
        # Repeats are interleaved across configurations, so that a change of load on a shared
        # machine hits all of them alike; each repeat times a renderer over at least
        # --min-seconds (a fast one over many calls), and each rate is the median over repeats.
        for r in renderers:
            call(r)
        seconds = interleaved_medians(
            [lambda r=r: call(r) for r in renderers],
            repeats=args.repeats,
            min_seconds=args.min_seconds,
        )
        rows = []
        for config, r, per_call in zip(configs, renderers, seconds, strict=True):
            err = (r(check) - exact).abs()
            views = args.batch * r.output_shape(rig.volume_shape)[0]
            rate = views / per_call
            rows.append((config, r.path, rate, float(err.max()), float(err.mean())))
        base = {config: rate for config, _, rate, _, _ in rows}
        ref_rate = base.get(BASELINE) or base[("grid_sample", "trilinear", 1, "plan")]
        for (backend, interpolation, k, taps), path, rate, emax, emean in rows:
            taps = taps if interpolation == "exact" and len(configs) == len(CONFIGS) else ""
            print(
                f"{method:<11}{backend:<12}{interpolation:<10}{k:>2}  {taps:<7}{path:<12}"
                f"{rate:>12,.0f}{rate / ref_rate:>11.1f}×{emax:>10.2e}{emean:>10.2e}"
            )
        if len(configs) == len(CONFIGS):
            summary[method] = (base[("plan", "exact", 1, "auto")], base[EXACT], ref_rate)
    if "mip" in summary:
        default, plan, grid = summary["mip"]
        print(
            f"exact MIP, default taps: {default:,.0f} views/s, {default / grid:.1f}× trilinear "
            f"grid_sample with 2 samples/voxel (target ≥ {TARGET_RATIO:g}× on one thread); "
            f"the plan's gather: {plan:,.0f} views/s ({plan / grid:.1f}×), "
            f"{torch.get_num_threads()} thread(s)"
        )
    if args.stages:
        _table_stages(args, rig, volumes)
    if args.compiled:
        _compiled_mip(args, rig, volumes, check, call)


def _table_stages(args, rig: Rig, volumes: torch.Tensor) -> dict:
    """Microseconds per volume of each step of the table path (the renderer's profiling hook
    :meth:`Renderer.profile_steps`), per taps."""
    result = {}
    for taps in ("voxels", "slabs"):
        r = Renderer(rig=rig, method="mip", mip_taps=taps).to(volumes.device)
        if r.table is None:
            print(f"exact MIP, mip_taps={taps}: path {r.path}, no table steps")
            continue
        c = r.chunk_size(volumes.shape[0], volumes.device)
        micro = {
            name: 1e6 * median_seconds(step, repeats=max(args.repeats, 20)) / c
            for name, step in r.profile_steps(volumes[:c])[0].items()
        }
        whole = 1e6 * median_seconds(lambda r=r: r(volumes), repeats=args.repeats)
        micro["whole call"] = whole / volumes.shape[0]
        parts = ", ".join(f"{name} {us:.1f}" for name, us in micro.items())
        n_taps = r.table.index.shape[1]
        print(
            f"exact MIP, mip_taps={taps} ({n_taps} taps per ray, chunks of {c}), µs per volume: "
            f"{parts}"
        )
        result[taps] = micro
    return result


def _compiled_mip(args, rig: Rig, volumes: torch.Tensor, check: torch.Tensor, call) -> dict:
    """Exact MIP fused by ``torch.compile`` against the default taps and the baseline."""
    from torchstereo.bench._compiled import (
        MIP_FORMULATIONS,
        compile_problem,
        compiled_mip,
        first_call,
    )

    label = "exact MIP fused by torch.compile"
    problem = "CUDA device (the fused kernels are timed on the CPU)" if volumes.is_cuda else None
    problem = problem or compile_problem()
    if problem is not None:
        print(f"{label}: NOT MEASURED ({problem})")
        return {}
    default = Renderer(rig=rig, method="mip")
    voxels = Renderer(rig=rig, method="mip", mip_taps="voxels")
    baseline = Renderer(
        rig=rig, method="mip", backend="grid_sample", interpolation="trilinear", samples_per_voxel=2
    )
    exact = Renderer(rig=rig, method="mip", mip_taps="plan")(check)
    fused, first = {}, {}
    for name in MIP_FORMULATIONS:
        kernel = compiled_mip(voxels, name)
        seconds, failure = first_call(kernel, volumes)
        if failure is not None:
            print(f"{label}, {name}: NOT MEASURED ({failure})")
            continue
        fused[name], first[name] = kernel, seconds
    names = ["default taps (eager)", *(f"compiled, {n}" for n in fused), "baseline"]
    fns = [lambda: call(default), *(lambda f=f: f(volumes) for f in fused.values())]
    seconds = interleaved_medians(
        [*fns, lambda: call(baseline)], repeats=args.repeats, min_seconds=args.min_seconds
    )
    views = args.batch * default.output_shape(rig.volume_shape)[0]
    rates = dict(zip(names, (views / s for s in seconds), strict=True))
    equal = {n: bool(torch.equal(f(check), exact)) for n, f in fused.items()}
    print(f"{label} ({torch.get_num_threads()} thread(s)), against the plan's pixels:")
    for name, rate in rates.items():
        formulation = name.removeprefix("compiled, ")
        extra = ""
        if formulation in fused:
            extra = (
                f"  pixel-exact: {'yes' if equal[formulation] else 'NO'}; first call "
                f"{first[formulation]:.1f} s (compiling, or loading from torch's cache)"
            )
        ratio = rate / rates["baseline"]
        print(f"  {name:<26}{rate:>12,.0f} views/s{ratio:>8.1f}× grid_tri{extra}")
    return rates


def _plan_cache_times(args) -> None:
    """Renderer construction with the plan built and with it read from the cache (``--plans``)."""
    import tempfile
    from pathlib import Path

    from torchstereo.render import plan_cache

    rig = Rig(
        n_cameras=2, beta=args.beta, axis=args.axis, projection=args.projection, size=args.size
    )
    header(f"render --plans: renderer construction, {rig}, {torch.get_num_threads()} thread(s)")
    print(f"{'method':<11}{'built s':>9}{'read s':>9}{'built/read':>12}{'file MB':>9}")

    saved = plan_cache.MIN_BUILD_SECONDS
    plan_cache.MIN_BUILD_SECONDS = 0.0  # write every plan, so that its read can be timed
    try:
        with tempfile.TemporaryDirectory() as folder:
            for method in args.methods:
                if method == "slice":
                    continue  # one slice: the plan of one point per pixel, never slow
                for old in Path(folder).iterdir():
                    old.unlink()
                Renderer(rig=rig, method=method, plan_cache=folder).build()  # writes the plan
                (path,) = Path(folder).iterdir()
                built, read = interleaved_medians(
                    [
                        lambda m=method: Renderer(rig=rig, method=m, plan_cache=False).build(),
                        lambda m=method: Renderer(rig=rig, method=m, plan_cache=folder).build(),
                    ],
                    repeats=args.repeats,
                    min_seconds=0.0,  # one construction per repeat
                )
                print(
                    f"{method:<11}{built:>9.3f}{read:>9.3f}{built / read:>11.1f}×"
                    f"{path.stat().st_size / 1e6:>9.1f}"
                )
    finally:
        plan_cache.MIN_BUILD_SECONDS = saved
    print(f"plans that build in under {saved:g} s are not written (MIN_BUILD_SECONDS)")
