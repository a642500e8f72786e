"""Benchmark of the DAVS geometry: ``build_davs`` per ring size, and ``karcher_mean`` against
pymanopt's ``TrustRegions`` (when pymanopt is installed) on the same points.

Library code: returns a :class:`DavsBenchResult`; ``davs bench davs`` prints it. pymanopt is
imported lazily and only here and in the tests; ``davs.geometry`` never imports it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from davs.geometry import davs as davs_mod
from davs.geometry.davs import build_davs
from davs.geometry.examples import example_ring
from davs.geometry.karcher import karcher_mean
from davs.geometry.sphere import distance

__all__ = ["DavsBenchResult", "KarcherComparison", "run_davs_bench", "pymanopt_karcher"]


@dataclass(frozen=True)
class KarcherComparison:
    """``karcher_mean`` against pymanopt on one point set.

    Attributes:
        n_points: number of unit vectors (the polygon vertices of a ring).
        ours_median_s: median time of :func:`karcher_mean` (s).
        pymanopt_median_s: median time of pymanopt's TrustRegions (s), or None.
        max_disagreement_rad: largest geodesic distance between the two answers over the
            compared point sets (rad), or None.
    """

    n_points: int
    ours_median_s: float
    pymanopt_median_s: float | None
    max_disagreement_rad: float | None

    @property
    def speedup(self) -> float | None:
        """``pymanopt_median_s / ours_median_s``, or None."""
        if self.pymanopt_median_s is None:
            return None
        return self.pymanopt_median_s / self.ours_median_s


@dataclass(frozen=True)
class DavsBenchResult:
    """Timings of the DAVS geometry (all medians, seconds).

    Attributes:
        build_median_s: ring size -> median time of ``build_davs``.
        stage_median_s: ring size -> {stage name -> median time}, where the time goes.
        karcher: one :class:`KarcherComparison` per ring size.
        repeats: timed calls per measurement.
        pymanopt_version: installed pymanopt version, or None when not importable.
    """

    build_median_s: dict[int, float]
    stage_median_s: dict[int, dict[str, float]]
    karcher: list[KarcherComparison]
    repeats: int
    pymanopt_version: str | None = None
    notes: list[str] = field(default_factory=list)


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return float(np.median(times))


def pymanopt_karcher(points: np.ndarray, initial: np.ndarray | None = None):
    """Solve the same Karcher problem with pymanopt (``F = 1/2 sum arccos(p . x_i)^2``).

    Uses ``pymanopt.manifolds.Sphere(3)`` and ``TrustRegions(min_gradient_norm=1e-12)`` with
    the analytic Euclidean gradient and Hessian, so the comparison is fair. Returns
    ``(point (3,), solve)`` where ``solve()`` reruns the optimisation (for timing).

    Raises:
        ImportError: pymanopt is not installed.
    """
    import pymanopt
    from pymanopt.manifolds import Sphere
    from pymanopt.optimizers import TrustRegions

    x = np.asarray(points, dtype=float)
    manifold = Sphere(3)

    def _h(p):
        c = np.clip(x @ p, -1.0, 1.0)
        th = np.arccos(c)
        s2 = np.maximum(1.0 - c * c, 1e-300)
        return c, th, s2

    @pymanopt.function.numpy(manifold)
    def cost(p):
        _, th, _ = _h(p)
        return 0.5 * float(th @ th)

    @pymanopt.function.numpy(manifold)
    def egrad(p):
        # d/dc 1/2 arccos(c)^2 = -arccos(c) / sqrt(1 - c^2)
        _, th, s2 = _h(p)
        return x.T @ (-th / np.sqrt(s2))

    @pymanopt.function.numpy(manifold)
    def ehess(p, xi):
        # d2/dc2 1/2 arccos(c)^2 = 1 / (1 - c^2) - arccos(c) c / (1 - c^2)^(3/2)
        c, th, s2 = _h(p)
        h2 = 1.0 / s2 - th * c / s2**1.5
        return x.T @ (h2 * (x @ xi))

    problem = pymanopt.Problem(manifold, cost, euclidean_gradient=egrad, euclidean_hessian=ehess)
    optimizer = TrustRegions(min_gradient_norm=1e-12, verbosity=0)
    if initial is None:
        s = x.sum(axis=0)
        initial = s / np.linalg.norm(s)

    def solve():
        return optimizer.run(problem, initial_point=np.array(initial, dtype=float)).point

    return solve(), solve


def _stage_times(scene, repeats: int) -> dict[str, float]:
    """Median time of each stage of ``build_davs`` (private stage functions)."""
    soi, cam, ctr, r = davs_mod._validate_inputs(*scene)
    dirs = davs_mod._project_soi(soi, ctr)
    _, coords = davs_mod._mean_frame(dirs, 80.0)
    hull = davs_mod._soi_polygon(coords, 1e-4)
    verts = dirs[hull]
    nxt, normals = davs_mod._edge_normals(verts)
    spacing = math.radians(2.0)
    return {
        "validate+project": _median_time(
            lambda: davs_mod._project_soi(davs_mod._validate_inputs(*scene)[0], ctr), repeats
        ),
        "spread check": _median_time(lambda: davs_mod._mean_frame(dirs, 80.0), repeats),
        "hull (gnomonic + monotone chain)": _median_time(
            lambda: davs_mod._soi_polygon(coords, 1e-4), repeats
        ),
        "boundary sampling": _median_time(
            lambda: davs_mod._sample_boundary(verts, nxt, normals, spacing), repeats
        ),
        "karcher mean": _median_time(lambda: karcher_mean(verts, validate=False), repeats),
    }


def run_davs_bench(
    sizes: tuple[int, ...] = (16, 36, 64),
    *,
    repeats: int = 200,
    pymanopt_repeats: int = 20,
    seeds: tuple[int, ...] = (0, 1, 2),
    with_pymanopt: bool = True,
) -> DavsBenchResult:
    """Time ``build_davs`` and ``karcher_mean`` on the example rings.

    Args:
        sizes: ring sizes (number of SOI points).
        repeats: timed calls per measurement of our code.
        pymanopt_repeats: timed calls per pymanopt measurement (it is much slower).
        seeds: rings per size over which the Karcher disagreement is maximised (timings use
            the first).
        with_pymanopt: compare against pymanopt when it is importable.

    Returns:
        A :class:`DavsBenchResult`.
    """
    if repeats < 1 or pymanopt_repeats < 1 or not sizes or not seeds:
        raise ValueError("repeats must be >= 1 and sizes, seeds non-empty")
    version = None
    notes: list[str] = []
    if with_pymanopt:
        try:
            import pymanopt

            version = str(getattr(pymanopt, "__version__", "unknown"))
        except ImportError:
            notes.append("pymanopt not importable: Karcher comparison skipped")
    build: dict[int, float] = {}
    stages: dict[int, dict[str, float]] = {}
    karcher: list[KarcherComparison] = []
    for n in sizes:
        scene = example_ring(n, seed=seeds[0])
        build[n] = _median_time(lambda scene=scene: build_davs(*scene), repeats)
        stages[n] = _stage_times(scene, repeats)
        verts0 = None
        worst = 0.0
        pym_time = None
        for k, seed in enumerate(seeds):
            sc = example_ring(n, seed=seed)
            d = build_davs(*sc)
            verts = (d.projected - d.center) / d.radius
            verts = verts / np.linalg.norm(verts, axis=1)[:, None]
            ours = karcher_mean(verts).point
            if k == 0:
                verts0 = verts
            if version is not None:
                point, solve = pymanopt_karcher(verts)
                worst = max(worst, float(distance(ours, point)))
                if k == 0:
                    pym_time = _median_time(solve, pymanopt_repeats)
        ours_t = _median_time(lambda v=verts0: karcher_mean(v), repeats)
        karcher.append(
            KarcherComparison(
                n_points=int(verts0.shape[0]),
                ours_median_s=ours_t,
                pymanopt_median_s=pym_time,
                max_disagreement_rad=worst if version is not None else None,
            )
        )
    return DavsBenchResult(
        build_median_s=build,
        stage_median_s=stages,
        karcher=karcher,
        repeats=repeats,
        pymanopt_version=version,
        notes=notes,
    )
