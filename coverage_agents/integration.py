"""Mass, first moment, centroid (11) and cost term (10) of a cell under a density.

Two methods:

* ``exact`` (the accurate one): Green's theorem turns each area integral into a contour
  integral of an antiderivative in x. For a Gaussian the antiderivatives of phi, x phi and
  x^2 phi are closed forms in erf and exp, so only smooth 1-D integrals along the edges are
  left; each edge is cut into pieces no longer than ``1.5 sigma_min`` and integrated with
  12-point Gauss-Legendre. The constant part of the density is integrated in closed form.
  Relative error <= 1e-9 against adaptive 2-D quadrature (test_integration.py).
* ``grid`` (the paper's): the cell's bounding box is sampled on a square grid of spacing
  ``resolution`` and phi is summed over the grid points inside the cell.

Everything is computed in coordinates centred on the generator p_i, so the cost term
1/2 int |q - p_i|^2 phi needs no cancelling subtraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import erf, erfc

from coverage_agents.density import Density
from coverage_agents.geometry import Point, Polygon

METHODS = ('exact', 'grid')
_GL_ORDER = 12
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_ORDER)
_GL_T = 0.5 * (_GL_X + 1.0)   # nodes on [0, 1]
_GL_WT = 0.5 * _GL_W          # weights on [0, 1]
_SQRT_HALF_PI = math.sqrt(0.5 * math.pi)
_INV_SQRT2 = 1.0 / math.sqrt(2.0)
#: Edge pieces are at most this many smallest standard deviations long.
_PIECE_SIGMAS = 1.5


@dataclass(frozen=True)
class CellMoments:
    """Integrals of one cell: M_Vi, L_Vi (about the world origin), C_Vi and H_i.

    ``centroid`` is None when the mass is zero (an empty cell).
    """

    mass: float
    first_moment: Point
    centroid: Point | None
    cost: float


def cell_moments(polygon: Polygon, generator: Point, density: Density,
                 method: str = 'exact', resolution: float = 0.01) -> CellMoments:
    """Integrate ``density`` over the convex counter-clockwise ``polygon``.

    Returns the mass, the first moment, the centroid and the cost term
    1/2 int_V |q - generator|^2 phi(q) dq. ``resolution`` [m] is the grid spacing of the
    ``grid`` method and is ignored by ``exact``.
    """
    if method == 'exact':
        m, mx, my, cost = _exact(polygon, generator, density)
    elif method == 'grid':
        m, mx, my, cost = _grid(polygon, generator, density, resolution)
    else:
        raise ValueError(f'integration method must be one of {METHODS}, got {method!r}')
    px, py = generator
    first = (mx + px * m, my + py * m)
    centroid = (px + mx / m, py + my / m) if m > 0.0 else None
    return CellMoments(mass=m, first_moment=first, centroid=centroid, cost=cost)


def _polygon_moments(poly: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Area, int x, int y, int (x^2 + y^2) of a polygon (closed forms)."""
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cr = x0 * y1 - x1 * y0
    a = 0.5 * float(cr.sum())
    sx = float(((x0 + x1) * cr).sum()) / 6.0
    sy = float(((y0 + y1) * cr).sum()) / 6.0
    ixx = float(((x0 * x0 + x0 * x1 + x1 * x1) * cr).sum()) / 12.0
    iyy = float(((y0 * y0 + y0 * y1 + y1 * y1) * cr).sum()) / 12.0
    return a, sx, sy, ixx + iyy


def _exact(polygon: Polygon, generator: Point,
           density: Density) -> tuple[float, float, float, float]:
    if len(polygon) < 3:
        return 0.0, 0.0, 0.0, 0.0
    px, py = generator
    poly = np.asarray(polygon, dtype=float) - (px, py)
    m = mx = my = cost = 0.0
    if density.constant > 0.0:
        a, sx, sy, i2 = _polygon_moments(poly)
        c = density.constant
        m, mx, my, cost = c * a, c * sx, c * sy, 0.5 * c * i2
    if not density.components:
        return m, mx, my, cost
    start = poly
    delta = np.roll(poly, -1, axis=0) - poly
    length = np.hypot(delta[:, 0], delta[:, 1])
    piece = _PIECE_SIGMAS * min(c.min_sigma for c in density.components)
    pieces = np.maximum(1, np.ceil(length / piece)).astype(int)
    # Nodes: for every edge e, piece j and Gauss point g: t = (j + t_g) / n_e.
    edge = np.repeat(np.arange(len(poly)), pieces)
    j = np.concatenate([np.arange(n) for n in pieces]).astype(float)
    n_e = pieces[edge].astype(float)
    t = (j[:, None] + _GL_T[None, :]) / n_e[:, None]
    xs = start[edge, 0][:, None] + t * delta[edge, 0][:, None]
    ys = start[edge, 1][:, None] + t * delta[edge, 1][:, None]
    wy = (_GL_WT[None, :] * (delta[edge, 1] / n_e)[:, None])  # dy weights
    for comp in density.components:
        lam = comp.precision
        a_xx, a_xy, a_yy = lam[0, 0], lam[0, 1], lam[1, 1]
        s = 1.0 / math.sqrt(a_xx)
        mux, muy = comp.mean[0] - px, comp.mean[1] - py
        dy = ys - muy
        cond = mux - a_xy * dy / a_xx            # conditional mean of x given y
        u = (xs - cond) / s
        coef = comp.weight * comp.norm * s * np.exp(-0.5 * (a_yy - a_xy * a_xy / a_xx) * dy * dy)
        # One antiderivative for the whole contour: from -inf, from +inf, or from the mean,
        # whichever keeps the values small where the cell lies (less cancellation).
        uv = (poly[:, 0] - (mux - a_xy * (poly[:, 1] - muy) / a_xx)) / s
        if uv.min() > 0.0:
            prim = -erfc(u * _INV_SQRT2)
        elif uv.max() < 0.0:
            prim = erfc(-u * _INV_SQRT2)
        else:
            prim = erf(u * _INV_SQRT2)
        f0 = coef * _SQRT_HALF_PI * prim
        e = coef * np.exp(-0.5 * u * u)
        f1 = cond * f0 - s * e
        f2 = (cond * cond + s * s) * f0 - (2.0 * cond * s + s * s * u) * e
        m += float((f0 * wy).sum())
        mx += float((f1 * wy).sum())
        my += float((ys * f0 * wy).sum())
        cost += 0.5 * float(((f2 + ys * ys * f0) * wy).sum())
    return m, mx, my, cost


def _grid(polygon: Polygon, generator: Point, density: Density,
          resolution: float) -> tuple[float, float, float, float]:
    if not resolution > 0.0:
        raise ValueError(f'grid resolution must be > 0, got {resolution}')
    if len(polygon) < 3:
        return 0.0, 0.0, 0.0, 0.0
    poly = np.asarray(polygon, dtype=float)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    # Cell-centred grid points on the global lattice, so neighbouring cells share no point.
    ix = np.arange(math.floor(lo[0] / resolution), math.ceil(hi[0] / resolution))
    iy = np.arange(math.floor(lo[1] / resolution), math.ceil(hi[1] / resolution))
    mx_, my_ = np.meshgrid((ix + 0.5) * resolution, (iy + 0.5) * resolution)
    gx, gy = mx_.ravel(), my_.ravel()
    inside = np.ones(gx.shape, dtype=bool)
    nxt = np.roll(poly, -1, axis=0)
    for (ax, ay), (bx, by) in zip(poly, nxt):
        inside &= (bx - ax) * (gy - ay) - (by - ay) * (gx - ax) >= 0.0
    gx, gy = gx[inside], gy[inside]
    phi = density(gx, gy) * (resolution * resolution)
    px, py = generator
    rx, ry = gx - px, gy - py
    m = float(phi.sum())
    return m, float((rx * phi).sum()), float((ry * phi).sum()), \
        0.5 * float(((rx * rx + ry * ry) * phi).sum())
