"""``python -m torchstereo.bench peer``: our orthographic MIP next to DiffDRR's ``Trilinear``
renderer (``reducefn="max"``), in the same process: 32³ → 32², β = 30°, batches of volumes.

DiffDRR (Gopalakrishnan & Golland, MICCAI workshop 2022) renders digitally reconstructed
radiographs. It is an optional benchmark dependency, never a runtime one: install it with
``pip install --no-deps diffdrr`` (its declared dependencies include pyvista, vtk, torchio and
timm; ``diffdrr.renderers`` itself needs only torch). Its ``DRR``/``Detector`` classes model a
C-arm with one point source, i.e. cone-beam (perspective) rays only, so they cannot express the
paper's orthographic cameras (Eq. 13). Its renderers, however, take arbitrary rays as
(source, target) point pairs, so the parallel rays of our :class:`~torchstereo.render.Rig` are
passed to ``diffdrr.renderers.Trilinear`` directly, bypassing ``DRR``: the same rays, the same
``grid_sample`` trilinear kernel, no geometric approximation.

What is compared (all float32, on ``--device``):

- ours: ``plan``/exact traversal (the default), ``plan``/trilinear and ``grid_sample``/trilinear
  with k samples per voxel, each rendering a whole batch per call;
- DiffDRR "matched": ``n_points`` = our number of samples per ray and the same ray parameters
  t_s (``alphamin = 0``, ``alphamax = 1`` on a segment from our first to our last sample), so it
  reads exactly our sample positions; one call per volume (its renderer takes one volume and a
  batch of poses; both cameras go in one call);
- DiffDRR "as shipped": its defaults, ``n_points = 500`` over the global ray-parameter range it
  computes itself, for rays from t = −R to t = +R (R = half the cube diagonal).

DiffDRR multiplies every sample by the ray length times the step (its rectangle rule), so its
"max" is max(value)·Δs; the images below are divided by that constant (read off a render of a
volume of ones). Numerical differences reported: against our exact traversal, against our
``grid_sample`` trilinear with the same samples, and against a model of DiffDRR's semantics
(our samples read by ``grid_sample`` with zero padding and no mask). If the last is at
float-rounding level, every difference comes from samples outside the cube, which DiffDRR reads
as 0 (zero padding) while ours are masked: the MIP of negative data is then biased towards 0.
"""

from __future__ import annotations

import argparse
import math

import torch
import torch.nn.functional as F
from torch import Tensor

from torchstereo.bench._common import header, interleaved_medians, markdown, plain, randn_rate
from torchstereo.render import Renderer, Rig, sample_parameters


def diffdrr_trilinear():
    """DiffDRR's ``Trilinear`` renderer class and version, or ``(None, reason)``."""
    try:
        import diffdrr
        from diffdrr.renderers import Trilinear
    except ImportError as error:
        return None, f"diffdrr is not importable ({error})"
    return Trilinear, getattr(diffdrr, "__version__", "unknown version")


def parallel_rays(rig: Rig, t_first: float, t_last: float, device) -> tuple[Tensor, Tensor]:
    """Source and target points of every pixel's orthographic ray, float32
    ``(cameras, H′·W′, 3)`` in DiffDRR's voxel-index frame (voxel (i, j, k) at (x, y, z) =
    (i, j, k)), at our ray parameters ``t_first`` and ``t_last``."""
    origins, directions = rig.rays()  # world frame, (cameras, H′, W′, 3)
    d, h, w = rig.volume_shape
    to_index = torch.tensor([w / 2 - 0.5, h / 2 - 0.5, d / 2 - 0.5], dtype=torch.float64)
    source = origins + t_first * directions + to_index
    target = origins + t_last * directions + to_index
    cameras = rig.n_cameras
    return (
        source.reshape(cameras, -1, 3).to(device, torch.float32),
        target.reshape(cameras, -1, 3).to(device, torch.float32),
    )


class DiffDRRMIP:
    """``(B, D, H, W)`` → ``(B, cameras, H′, W′)`` MIP through ``diffdrr.renderers.Trilinear``.

    ``samples_per_voxel=k`` reads our sample positions (``matched``); ``None`` uses DiffDRR's own
    ray-parameter range and ``n_points`` (``as shipped``). DiffDRR takes its volume indexed
    ``[x, y, z]``, ours is ``[z, y, x]``: it is passed as ``volume.permute(2, 1, 0)``.
    """

    def __init__(
        self,
        trilinear_cls,
        rig: Rig,
        *,
        samples_per_voxel: int | None,
        n_points: int = 500,
        device=None,
    ) -> None:
        self.rig = rig
        self.renderer = trilinear_cls(reducefn="max")
        if samples_per_voxel is not None:
            t = sample_parameters(rig, samples_per_voxel)
            self.n_points = int(t.numel())
            self.range = {"alphamin": 0.0, "alphamax": 1.0}
            self.source, self.target = parallel_rays(rig, float(t[0]), float(t[-1]), device)
        else:
            radius = 0.5 * math.sqrt(sum(n * n for n in rig.volume_shape))
            self.n_points = n_points
            self.range = {}
            self.source, self.target = parallel_rays(rig, -radius, radius, device)
        self.ones = torch.ones(rig.n_cameras, 1, self.source.shape[1], device=device)
        d, h, w = rig.volume_shape
        unit = torch.ones(d, h, w, device=device)
        self.step = float(self._raw(unit).amax())  # Δα of DiffDRR's rectangle rule

    def _raw(self, volume: Tensor) -> Tensor:
        out = self.renderer(
            volume.permute(2, 1, 0),
            self.source,
            self.target,
            self.ones,
            n_points=self.n_points,
            **self.range,
        )
        return out.view(self.rig.n_cameras, *self.rig.image_shape)

    def sample_points(self) -> Tensor:
        """The points DiffDRR samples, in our world frame: ``(cameras, H′·W′, n_points, 3)``."""
        alphas = torch.linspace(0, 1, self.n_points, dtype=torch.float64)
        if self.range:
            lo, hi = self.range["alphamin"], self.range["alphamax"]
        else:
            lo, hi = _diffdrr_alpha_range(
                self.source.double().cpu(), self.target.double().cpu(), self.rig.volume_shape
            )
        alphas = lo + alphas * (hi - lo)
        src, tgt = self.source.double().cpu(), self.target.double().cpu()
        d, h, w = self.rig.volume_shape
        to_index = torch.tensor([w / 2 - 0.5, h / 2 - 0.5, d / 2 - 0.5], dtype=torch.float64)
        points = src[:, :, None] + alphas[None, None, :, None] * (tgt - src)[:, :, None]
        return points - to_index

    def __call__(self, volumes: Tensor) -> Tensor:
        return torch.stack([self._raw(v) for v in volumes]) / self.step


def _diffdrr_alpha_range(source: Tensor, target: Tensor, shape) -> tuple[float, float]:
    """DiffDRR 0.6's global ray-parameter range: entry/exit of the box between the planes
    −0.5 and dims + 0.5 (voxel-index frame; one voxel beyond the far faces), min and max over
    rays, clipped to [0, 1]."""
    d, h, w = shape
    dims = torch.tensor([w, h, d], dtype=torch.float64)
    sdd = target - source + 1e-8
    a0 = (-0.5 - source) / sdd
    a1 = (dims + 0.5 - source) / sdd
    lo = torch.minimum(a0, a1).amax(dim=-1).clamp(min=0.0)
    hi = torch.maximum(a0, a1).amin(dim=-1).clamp(max=1.0)
    return float(lo.min()), float(hi.max())


def zero_padded_mip(volumes: Tensor, points: Tensor, rig: Rig) -> Tensor:
    """MIP of trilinear samples at ``points`` (world frame, ``(cameras, R, S, 3)``) read with
    zero padding and no mask: DiffDRR's semantics, with our sample positions."""
    d, h, w = rig.volume_shape
    scale = torch.tensor([2.0 / w, 2.0 / h, 2.0 / d], dtype=torch.float64)
    cameras, rays, samples, _ = points.shape
    grid = (points * scale).reshape(1, cameras * rays, samples, 1, 3).to(volumes)
    out = []
    for v in volumes:
        s = F.grid_sample(
            v[None, None], grid, mode="bilinear", padding_mode="zeros", align_corners=False
        )
        out.append(s.view(cameras, rays, samples).amax(dim=-1).view(cameras, *rig.image_shape))
    return torch.stack(out)


def outside_fraction(points: Tensor, rig: Rig) -> float:
    """Fraction of sample points outside the cube (where DiffDRR reads zeros)."""
    d, h, w = rig.volume_shape
    half = torch.tensor([w / 2, h / 2, d / 2], dtype=torch.float64)
    return float((points.abs() >= half).any(dim=-1).double().mean())


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m torchstereo.bench peer",
        description=plain(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--size", type=int, default=32, help="cube edge in voxels (default 32)")
    p.add_argument("--beta", type=float, default=30.0, help="stereo angle in degrees")
    p.add_argument("--batch", type=int, default=256, help="volumes per timed call (256)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats, median reported")
    p.add_argument("--ks", type=int, nargs="+", default=[1, 2], help="samples per voxel")
    p.add_argument(
        "--min-time",
        type=float,
        default=1.0,
        help="seconds of calls per timed repeat (fast renderers repeat the batch)",
    )
    p.add_argument("--n-points", type=int, default=500, help="DiffDRR 'as shipped' n_points")
    p.add_argument("--check", type=int, default=16, help="volumes for the numerical comparison")
    p.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (CPU)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    for key in ("size", "batch", "repeats", "n_points", "check"):
        if getattr(args, key) < 1:
            p.error(f"--{key.replace('_', '-')} must be >= 1, got {getattr(args, key)}")
    if args.n_points < 2 or min(args.ks) < 1:
        p.error("--n-points must be >= 2 and --ks >= 1")
    return args


EXACT = "ours plan exact (default)"


def main(argv: list[str]) -> dict:
    """Time and compare; returns the rows (also printed as a Markdown table)."""
    args = _parse(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA requested but torch.cuda.is_available() is False: nothing measured.")
        return {"rows": [], "diffdrr": None}
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    size = args.size
    header(f"peer: orthographic MIP {size}³ → {size}², β = {args.beta:g}°, {device}")
    print(f"baseline torch.randn: {randn_rate(size**3, args.batch):,.0f} volumes/s (CPU)")
    rig = Rig(n_cameras=2, beta=args.beta, size=size)
    gen = torch.Generator().manual_seed(args.seed)
    volumes = torch.randn(args.batch, size, size, size, generator=gen).to(device)
    checks = torch.randn(args.check, size, size, size, generator=gen).to(device)
    ours = _our_renderers(rig, args.ks, device)
    trilinear_cls, version = diffdrr_trilinear()
    peers = _peer_renderers(trilinear_cls, version, rig, args, device)
    candidates = {**ours, **peers}
    rates = _rates(candidates, volumes, rig.n_cameras, args, device)
    rows = _compare(candidates, rates, ours, peers, checks, rig)
    _print_table(rows)
    if peers:
        _print_verdict(rates, peers)
    return {"rows": rows, "diffdrr": None if trilinear_cls is None else version}


def _our_renderers(rig: Rig, ks: list[int], device) -> dict[str, Renderer]:
    """Our exact traversal, then plan and grid_sample trilinear for every k."""
    ours = {EXACT: Renderer(rig=rig).to(device)}
    for k in ks:
        for backend in ("plan", "grid_sample"):
            ours[f"ours {backend} trilinear k={k}"] = Renderer(
                rig=rig, backend=backend, interpolation="trilinear", samples_per_voxel=k
            ).to(device)
    return ours


def _peer_renderers(
    trilinear_cls, version: str, rig: Rig, args: argparse.Namespace, device
) -> dict[str, DiffDRRMIP]:
    """DiffDRR matched to our samples for every k and as shipped; none (said so) without it."""
    if trilinear_cls is None:
        print(
            f"DiffDRR NOT MEASURED: {version}. Install it with `pip install --no-deps diffdrr` "
            "(an optional benchmark dependency); only our renderers were timed."
        )
        return {}
    print(f"DiffDRR {version}: diffdrr.renderers.Trilinear(reducefn='max'), parallel rays")
    peers = {}
    for k in args.ks:
        peers[f"DiffDRR matched k={k}"] = DiffDRRMIP(
            trilinear_cls, rig, samples_per_voxel=k, device=device
        )
    peers[f"DiffDRR as shipped (n_points={args.n_points})"] = DiffDRRMIP(
        trilinear_cls, rig, samples_per_voxel=None, n_points=args.n_points, device=device
    )
    return peers


def _rates(
    candidates: dict, volumes: Tensor, n_cameras: int, args: argparse.Namespace, device
) -> dict[str, float]:
    """Views per second of every candidate on the whole batch (timings synchronised)."""

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    for fn in candidates.values():
        fn(volumes[:2])
    sync()
    # interleaved: a change of load hits every candidate alike
    calls = [lambda fn=fn: (fn(volumes), sync()) for fn in candidates.values()]
    seconds = interleaved_medians(calls, repeats=args.repeats, min_seconds=args.min_time)
    views = args.batch * n_cameras
    return {name: views / s for name, s in zip(candidates, seconds, strict=True)}


def _compare(
    candidates: dict, rates: dict, ours: dict, peers: dict, checks: Tensor, rig: Rig
) -> list[dict]:
    """One row per candidate: its rate and differences from our exact traversal, and for a
    DiffDRR setting its samples and its differences from our models of it."""
    exact = ours[EXACT](checks)
    rows = []
    for name, fn in candidates.items():
        images = fn(checks)
        err = (images - exact).abs()
        row = dict(
            name=name,
            views_per_s=rates[name],
            ours_exact_over=rates[EXACT] / rates[name],
            max_vs_exact=float(err.max()),
            mean_vs_exact=float(err.mean()),
        )
        if name in peers:
            row.update(_peer_differences(name, peers[name], images, ours, checks, rig))
        rows.append(row)
    return rows


def _peer_differences(
    name: str, peer: DiffDRRMIP, images: Tensor, ours: dict, checks: Tensor, rig: Rig
) -> dict:
    """Samples per ray, spacing and share outside the cube of a DiffDRR setting; its images'
    differences from the zero-padding model and from ours on the same samples; its MIP of
    all-negative data next to ours."""
    points = peer.sample_points()
    row = dict(
        samples_per_ray=peer.n_points,
        outside=outside_fraction(points, rig),
        spacing=float((points[0, 0, 1] - points[0, 0, 0]).norm()),
    )
    model = zero_padded_mip(checks.cpu(), points, rig)
    row["max_vs_zero_padded"] = float((images.cpu() - model).abs().max())
    twin = name.replace("DiffDRR matched", "ours grid_sample trilinear")
    if twin in ours:
        gap = (images - ours[twin](checks)).abs()
        row["max_vs_same_samples"] = float(gap.max())
        row["frac_differing"] = float((gap > 1e-5).double().mean())
    negative = checks - 5.0
    row["neg_mean"] = float(peer(negative).mean())
    row["neg_mean_ours"] = float(ours[EXACT](negative).mean())
    return row


def _print_table(rows: list[dict]) -> None:
    def cell(row, key, spec):
        return format(row[key], spec) if key in row else "—"

    columns = [
        "renderer",
        "views/s",
        "ours exact ÷ this",
        "max / mean abs. diff. vs exact",
        "samples per ray",
        "spacing (voxels)",
        "samples outside cube",
        "max abs. diff. vs ours, same samples",
        "pixels differing",
        "max abs. diff. vs zero-padding model",
        "mean MIP of g − 5 (ours exact)",
    ]
    table = [
        [
            r["name"],
            f"{r['views_per_s']:,.0f}",
            f"{r['ours_exact_over']:.1f}",
            f"{r['max_vs_exact']:.3g} / {r['mean_vs_exact']:.3g}",
            cell(r, "samples_per_ray", "d"),
            cell(r, "spacing", ".3f"),
            cell(r, "outside", ".1%"),
            cell(r, "max_vs_same_samples", ".3g"),
            cell(r, "frac_differing", ".1%"),
            cell(r, "max_vs_zero_padded", ".2g"),
            f"{r['neg_mean']:.3f} ({r['neg_mean_ours']:.3f})" if "neg_mean" in r else "—",
        ]
        for r in rows
    ]
    print(markdown(columns, table))


def _print_verdict(rates: dict[str, float], peers: dict) -> None:
    exact_rate = rates[EXACT]
    best_peer = max(rates[name] for name in peers)
    shipped = next(iter(n for n in peers if "shipped" in n))
    print(
        f"ours (plan, exact) renders {exact_rate / best_peer:.1f}× the views per second of "
        f"the fastest DiffDRR setting, and {exact_rate / rates[shipped]:.1f}× DiffDRR as shipped"
    )
