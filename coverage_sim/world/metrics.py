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

from coverage_agents.core.density import Density
from coverage_agents.core.geometry import ConvexDomain, Polygon, voronoi_cell
from coverage_agents.core.integration import cells_moments
from coverage_sim.world.plant import overlapping_pairs, pairwise_min_distance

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


#: The most contacts a :class:`ContactCounter` describes (it counts every one).
MAX_CONTACT_EVENTS = 1000


@dataclass
class ContactEvent:
    """One contact of two robots' disks: the time it began [s] (NaN: not given), the pair
    (i < j), the smallest centre distance [m] seen while it lasted, and the time it ended
    (None: still touching at the last update).
    """

    start: float
    pair: tuple[int, int]
    min_distance: float
    end: float | None = None


class ContactCounter:
    """Counts collisions as events: a pair whose disks start to overlap (centre distance
    < r_i + r_j) counts once, again only after it has separated; and boundary exits: a robot
    whose centre leaves the domain counts once per exit. The first MAX_CONTACT_EVENTS
    contacts are described in :attr:`events`.
    """

    def __init__(self, radii: NDArray[np.float64], domain: ConvexDomain) -> None:
        self.radii = np.asarray(radii, dtype=float)
        self.domain = domain
        self._touching: set[tuple[int, int]] = set()
        self._outside: set[int] = set()
        self._open: dict[tuple[int, int], ContactEvent] = {}
        self.events: list[ContactEvent] = []
        self.collisions = 0
        self.boundary_exits = 0

    def update(self, xy: NDArray[np.float64], t: float = math.nan) -> tuple[int, int]:
        """Account the configuration (at time ``t`` [s]); returns the new (collisions, exits)
        it added.
        """
        pairs = overlapping_pairs(xy, self.radii)
        started = pairs - self._touching
        new_c = len(started)
        for pair in self._touching - pairs:
            ended = self._open.pop(pair, None)
            if ended is not None:
                ended.end = t
        for pair in sorted(started):
            if len(self.events) < MAX_CONTACT_EVENTS:
                self._open[pair] = ContactEvent(t, pair, math.inf)
                self.events.append(self._open[pair])
        for (i, j), event in self._open.items():
            d = math.hypot(xy[i][0] - xy[j][0], xy[i][1] - xy[j][1])
            event.min_distance = min(event.min_distance, float(d))
        self._touching = pairs
        outside = {i for i, p in enumerate(xy) if not self.domain.contains(p, tol=1e-9)}
        new_e = len(outside - self._outside)
        self._outside = outside
        self.collisions += new_c
        self.boundary_exits += new_e
        return new_c, new_e


#: |v| [m/s] below which a speed has no sign for the sign-change count (rest, round-off).
SIGN_SPEED = 1e-4


@dataclass(frozen=True)
class MotionQuality:
    """How the robots move over the last half of a run, per robot (arrays of length n):
    mean |v| [m/s], mean |w| [rad/s], the fraction of tick-to-tick steps where v changes
    sign (both speeds above SIGN_SPEED), the path length driven [m]; the path in the last
    5 s [m] and the largest |v| [m/s] and |w| [rad/s] over the whole run. Per tick (T,):
    the means over the robots of |v| and |w|, the fraction of robots whose v changed sign at
    that tick and the mean path driven so far [m].
    """

    mean_abs_v: NDArray[np.float64]
    mean_abs_w: NDArray[np.float64]
    sign_change_fraction: NDArray[np.float64]
    path_m: NDArray[np.float64]
    path_last_5s_m: NDArray[np.float64]
    max_abs_v: float
    max_abs_w: float
    tick_abs_v: NDArray[np.float64]
    tick_abs_w: NDArray[np.float64]
    tick_sign_changes: NDArray[np.float64]
    tick_path_m: NDArray[np.float64]

    def summary(self) -> dict[str, object]:
        """The summary.json keys: team means, worst robots and the per-robot lists."""
        def floats(a: NDArray[np.float64]) -> list[float]:
            return [float(x) for x in a]
        return {
            'mean_abs_v_last_half': float(self.mean_abs_v.mean()),
            'mean_abs_w_last_half': float(self.mean_abs_w.mean()),
            'v_sign_change_fraction_last_half': float(self.sign_change_fraction.mean()),
            'path_last_half_m': float(self.path_m.mean()),
            'path_last_5s_max_m': float(self.path_last_5s_m.max()),
            'max_abs_v': self.max_abs_v,
            'max_abs_w': self.max_abs_w,
            'per_robot_last_half': {
                'mean_abs_v': floats(self.mean_abs_v), 'mean_abs_w': floats(self.mean_abs_w),
                'v_sign_change_fraction': floats(self.sign_change_fraction),
                'path_m': floats(self.path_m)},
        }


def motion_quality(t: NDArray[np.float64], states: NDArray[np.float64]) -> MotionQuality:
    """Motion quality of the (T, n, 5) states (x, y, theta, v, w) sampled at times t (T,)."""
    states = np.asarray(states, dtype=float)
    count = len(states)
    v, w = states[:, :, 3], states[:, :, 4]
    moving = np.abs(v) > SIGN_SPEED
    flips = np.zeros(v.shape)
    flips[1:] = (np.sign(v[1:]) != np.sign(v[:-1])) & moving[1:] & moving[:-1]
    step = np.zeros(v.shape)
    step[1:] = np.hypot(*np.diff(states[:, :, :2], axis=0).transpose(2, 0, 1))
    half = count // 2
    t = np.asarray(t, dtype=float)
    last = np.zeros(count, dtype=bool)   # steps (k-1 -> k) within the last 5 s
    last[1:] = t[:-1] >= t[-1] - 5.0 - 1e-9
    flip_rate = flips[half + 1:].mean(axis=0) if count - half > 1 else np.zeros(v.shape[1])
    return MotionQuality(
        mean_abs_v=np.abs(v[half:]).mean(axis=0), mean_abs_w=np.abs(w[half:]).mean(axis=0),
        sign_change_fraction=flip_rate, path_m=step[half + 1:].sum(axis=0),
        path_last_5s_m=step[last].sum(axis=0), max_abs_v=float(np.abs(v).max()),
        max_abs_w=float(np.abs(w).max()), tick_abs_v=np.abs(v).mean(axis=1),
        tick_abs_w=np.abs(w).mean(axis=1), tick_sign_changes=flips.mean(axis=1),
        tick_path_m=np.cumsum(step.mean(axis=1)))


def converged_time(t: NDArray[np.float64], mse: NDArray[np.float64],
                   threshold: float = CONVERGED_MSE) -> float | None:
    """First time MSE < threshold, None if never."""
    idx = np.nonzero(np.asarray(mse) < threshold)[0]
    return float(t[idx[0]]) if len(idx) else None


def finite_or_none(value: float) -> float | None:
    """JSON-friendly: None for inf/NaN."""
    return float(value) if math.isfinite(value) else None


def estimation_errors(truth: NDArray[np.float64], estimates: NDArray[np.float64]
                      ) -> dict[str, float]:
    """How far what the agents took for their states was from the truth: RMS and largest
    position error [m], RMS heading [rad], speed [m/s] and yaw-rate error [rad/s], over the
    (T, n, 5) states and estimates (x, y, theta, v, w) at the same times (NaN estimates,
    no step, left out).
    """
    e = np.asarray(estimates, dtype=float) - np.asarray(truth, dtype=float)
    known = np.all(np.isfinite(e), axis=-1)
    if not known.any():
        return {'position_rms_m': math.nan, 'position_max_m': math.nan,
                'heading_rms_rad': math.nan, 'speed_rms_mps': math.nan,
                'yaw_rate_rms_radps': math.nan}
    e = e[known]
    position = np.hypot(e[:, 0], e[:, 1])
    heading = np.remainder(e[:, 2] + math.pi, 2.0 * math.pi) - math.pi
    return {'position_rms_m': float(np.sqrt(np.mean(position ** 2) / 2.0)),
            'position_max_m': float(position.max()),
            'heading_rms_rad': float(np.sqrt(np.mean(heading ** 2))),
            'speed_rms_mps': float(np.sqrt(np.mean(e[:, 3] ** 2))),
            'yaw_rate_rms_radps': float(np.sqrt(np.mean(e[:, 4] ** 2)))}
