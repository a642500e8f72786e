"""``davs plot-davs`` and ``davs bench davs``: the DAVS geometry's commands (they print)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from davs.cli.args import add_verbose, int_at_least, out_file, setup_logging

_NPZ_KEYS = ("soi_world", "camera_world", "center", "radius")


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    """Add ``plot-davs`` to the top-level subparsers and ``davs`` to ``davs bench``'s."""
    p = sub.add_parser(
        "plot-davs",
        help="draw a DAVS in 3-D (PNG): hemisphere, SOI, ∂M', triangle, ω-sector",
        description=(
            "Draw the Dynamic Active Vision Space for a SOI ring and camera. Without --input "
            "it uses the built-in example ring."
        ),
    )
    p.add_argument(
        "--input",
        type=Path,
        default=None,
        metavar="FILE.npz",
        help="arrays soi_world (N,3), camera_world (3,), center (3,), radius (scalar)",
    )
    p.add_argument("--omega", type=float, default=1.0, help="sector parameter in [0, 1]")
    p.add_argument("--out", type=out_file, default="davs.png", metavar="PNG",
                   help="output file")
    p.add_argument("--dpi", type=int_at_least(10), default=120)
    add_verbose(p)
    p.set_defaults(func=cmd_plot_davs)

    b = bench_sub.add_parser(
        "davs",
        help="median time of build_davs (16/36/64 points) and karcher_mean vs pymanopt",
    )
    b.add_argument("--repeats", type=int_at_least(1), default=200,
                   help="timed calls per measurement")
    b.add_argument(
        "--pymanopt-repeats", type=int_at_least(1), default=20,
        help="timed pymanopt solves per size"
    )
    b.add_argument("--no-pymanopt", action="store_true", help="skip the pymanopt comparison")
    add_verbose(b)
    b.set_defaults(func=cmd_bench_davs)


def _load_npz(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    import zipfile

    try:
        data = np.load(path)  # allow_pickle=False: a text file is refused as a pickle
    except (ValueError, EOFError, zipfile.BadZipFile):
        raise ValueError(f"{path} is not an .npz archive") from None
    if not isinstance(data, np.lib.npyio.NpzFile):  # a single .npy array
        raise ValueError(f"{path} is not an .npz archive (it holds one array)")
    with data:
        missing = [k for k in _NPZ_KEYS if k not in data.files]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing} (need {list(_NPZ_KEYS)})")
        radius = np.asarray(data["radius"], dtype=float)
        if radius.size != 1:
            raise ValueError(f"{path}: radius must be a scalar, got shape {radius.shape}")
        return (
            np.asarray(data["soi_world"], dtype=float),
            np.asarray(data["camera_world"], dtype=float),
            np.asarray(data["center"], dtype=float),
            float(radius.reshape(())),
        )


def cmd_plot_davs(args: argparse.Namespace) -> int:
    """Build the DAVS (example ring or ``--input``) and save its picture."""
    setup_logging(args.verbose)
    from davs.geometry import build_davs, example_ring
    from davs.viz import save_davs_png

    try:
        if args.input is None:
            soi, cam, center, radius = example_ring()
        else:
            soi, cam, center, radius = _load_npz(args.input)
        davs = build_davs(soi, cam, center, radius)
        out = save_davs_png(args.out, davs, soi, omega=args.omega, dpi=args.dpi)
    except (OSError, ValueError) as exc:
        print(f"davs plot-davs: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"wrote {out}  (polygon {davs.projected.shape[0]} vertices, "
        f"theta1={np.degrees(davs.theta1):.1f} deg, theta2={np.degrees(davs.theta2):.1f} deg, "
        f"camera {'inside' if davs.inside else 'outside'} M')"
    )
    return 0


def cmd_bench_davs(args: argparse.Namespace) -> int:
    """Run :func:`davs.bench.davs_bench.run_davs_bench` and print its medians."""
    setup_logging(args.verbose)
    from davs.bench.davs_bench import run_davs_bench

    if args.repeats < 1 or args.pymanopt_repeats < 1:
        print("davs bench davs: error: repeats must be >= 1", file=sys.stderr)
        return 2
    res = run_davs_bench(
        repeats=args.repeats,
        pymanopt_repeats=args.pymanopt_repeats,
        with_pymanopt=not args.no_pymanopt,
    )
    us = 1e6
    print(f"build_davs (median of {res.repeats} calls; target <= 500 us for 36 points)")
    for n, t in res.build_median_s.items():
        print(f"  {n:3d} points: {t * us:8.1f} us")
    print("where the time goes (medians, us):")
    for n, stages in res.stage_median_s.items():
        rest = res.build_median_s[n] - sum(stages.values())
        parts = ", ".join(f"{k} {v * us:.1f}" for k, v in stages.items())
        print(f"  {n:3d} points: {parts}, rest (P1/P2, sector, Davs) {rest * us:.1f}")
    print("karcher_mean vs pymanopt TrustRegions (analytic gradient and Hessian)")
    for k, n in zip(res.karcher, res.build_median_s, strict=True):
        line = f"  {n:3d}-point ring ({k.n_points} vertices): ours {k.ours_median_s * us:7.1f} us"
        if k.pymanopt_median_s is not None:
            line += (
                f", pymanopt {k.pymanopt_median_s * us:8.1f} us, speed-up {k.speedup:5.1f}x, "
                f"max disagreement {k.max_disagreement_rad:.1e} rad"
            )
        print(line)
    if res.pymanopt_version is not None:
        print(f"  (pymanopt {res.pymanopt_version})")
    for note in res.notes:
        print(f"  note: {note}")
    return 0
