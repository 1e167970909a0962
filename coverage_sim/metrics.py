"""Coverage metrics of a configuration, one implementation for the reference simulation, the
runner's summary and the analysis of bags.

H (10) and MSE = mean_i |p_i - C_Vi|^2 use the exact Voronoi partition of all robots (the
observer's view, not any one robot's), integrated with the accurate method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coverage_agents.density import Density
from coverage_agents.geometry import ConvexDomain, Polygon, voronoi_cell
from coverage_agents.integration import cells_moments
from coverage_sim.plant import overlapping_pairs, pairwise_min_distance

#: MSE below which a run counts as converged [m^2] (summary.json converged_time_s).
CONVERGED_MSE = 1e-4


@dataclass(frozen=True)
class CoverageFrame:
    """Metrics of one configuration of robots."""

    H: float
    mse: float
    centroids: NDArray[np.float64]   # (n, 2)
    errors: NDArray[np.float64]      # (n,) |p_i - C_Vi| [m]
    cells: list[Polygon]
    min_distance: float


def coverage_frame(xy: NDArray[np.float64], domain: ConvexDomain,
                   density: Density) -> CoverageFrame:
    """Cells, centroids, H and MSE of the robots at positions ``xy`` (n, 2)."""
    n = len(xy)
    pts = [(float(x), float(y)) for x, y in xy]
    ids = list(range(n))
    found = [voronoi_cell(pts[i], pts[:i] + pts[i + 1:], domain, robot_id=i,
                          neighbour_ids=ids[:i] + ids[i + 1:]) for i in range(n)]
    cells: list[Polygon] = [c.polygon for c in found]
    moms = cells_moments(cells, [c.generator for c in found], density)
    cents = np.empty((n, 2))
    h = 0.0
    for i, mom in enumerate(moms):
        cents[i] = mom.centroid if mom.centroid is not None else domain.project(pts[i])
        h += mom.cost
    err = np.hypot(*(xy - cents).T)
    return CoverageFrame(H=h, mse=float(np.mean(err ** 2)), centroids=cents, errors=err,
                         cells=cells, min_distance=pairwise_min_distance(xy))


class ContactCounter:
    """Counts collisions as events: a pair whose disks start to overlap (centre distance
    < r_i + r_j) counts once, again only after it has separated; and boundary exits: a robot
    whose centre leaves the domain counts once per exit.
    """

    def __init__(self, radii: NDArray[np.float64], domain: ConvexDomain) -> None:
        self.radii = np.asarray(radii, dtype=float)
        self.domain = domain
        self._touching: set[tuple[int, int]] = set()
        self._outside: set[int] = set()
        self.collisions = 0
        self.boundary_exits = 0

    def update(self, xy: NDArray[np.float64]) -> tuple[int, int]:
        """Account the configuration; returns the new (collisions, exits) it added."""
        pairs = overlapping_pairs(xy, self.radii)
        new_c = len(pairs - self._touching)
        self._touching = pairs
        outside = {i for i, p in enumerate(xy) if not self.domain.contains(p, tol=1e-9)}
        new_e = len(outside - self._outside)
        self._outside = outside
        self.collisions += new_c
        self.boundary_exits += new_e
        return new_c, new_e


def converged_time(t: NDArray[np.float64], mse: NDArray[np.float64],
                   threshold: float = CONVERGED_MSE) -> float | None:
    """First time MSE < threshold, None if never."""
    idx = np.nonzero(np.asarray(mse) < threshold)[0]
    return float(t[idx[0]]) if len(idx) else None


def finite_or_none(value: float) -> float | None:
    """JSON-friendly: None for inf/NaN."""
    return float(value) if math.isfinite(value) else None
