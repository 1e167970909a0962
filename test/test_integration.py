"""Masses, centroids and H of cells: the exact method meets 1e-9 against adaptive quadrature,
the grid method agrees within its resolution, and (12) matches a finite difference of H."""

import math

import numpy as np
import pytest

from coverage_agents.density import density_from_config
from coverage_agents.geometry import ConvexDomain, voronoi_cell
from coverage_agents.integration import cell_moments
from coverage_sim.metrics import coverage_frame
from coverage_sim.quadrature import reference_moments

SQUARE = ConvexDomain.rectangle(2.0, 2.0)
GAUSSIAN = {'type': 'gaussian_mixture', 'normalization': 'paper',
            'components': [{'mean': [1.0, 1.0], 'sigma': 0.2}]}
BIMODAL = {'type': 'gaussian_mixture', 'normalization': 'paper',
           'components': [{'mean': [1 / 3, 1 / 3], 'sigma': 0.18},
                          {'mean': [5 / 3, 5 / 3], 'sigma': 0.18}]}
FULL_COV = {'type': 'gaussian_mixture', 'normalization': 'pdf', 'offset': 0.05,
            'components': [{'weight': 2.0, 'mean': [0.7, 1.2],
                            'covariance': [[0.05, 0.02], [0.02, 0.03]]}]}
UNIFORM = {'type': 'uniform', 'value': 2.0}
DENSITIES = {'gaussian': GAUSSIAN, 'bimodal': BIMODAL, 'full_cov': FULL_COV,
             'uniform': UNIFORM}


def random_cells(seed, n=20):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0.0, 2.0, (n, 2))
    return pts, [voronoi_cell(pts[i], np.delete(pts, i, 0), SQUARE) for i in range(n)]


@pytest.mark.parametrize('name', sorted(DENSITIES))
def test_exact_method_meets_1e9_against_adaptive_quadrature(name):
    density = density_from_config(DENSITIES[name])
    pts, cells = random_cells(3, n=8)
    for p, cell in zip(pts, cells):
        mom = cell_moments(cell.polygon, cell.generator, density, 'exact')
        ref = reference_moments(cell.polygon, density, tuple(p))
        got = np.array([mom.mass, *mom.first_moment, mom.cost])
        assert np.all(np.abs(got - ref) <= 1e-9 * np.abs(ref)), (got, ref)


@pytest.mark.parametrize('name', sorted(DENSITIES))
def test_masses_sum_to_the_domain_mass_and_centroids_lie_in_cells(name):
    density = density_from_config(DENSITIES[name])
    pts, cells = random_cells(5)
    moms = [cell_moments(c.polygon, c.generator, density) for c in cells]
    whole = cell_moments(SQUARE.vertices, (0.0, 0.0), density)
    assert sum(m.mass for m in moms) == pytest.approx(whole.mass, rel=1e-12)
    from coverage_agents.geometry import polygon_contains
    for m, c in zip(moms, cells):
        assert polygon_contains(c.polygon, m.centroid, tol=1e-9)


@pytest.mark.parametrize('name', ['gaussian', 'bimodal'])
def test_grid_method_agrees_within_its_resolution(name):
    density = density_from_config(DENSITIES[name])
    pts, cells = random_cells(7)
    for h in (0.02, 0.005):
        worst = 0.0
        for c in cells:
            exact = cell_moments(c.polygon, c.generator, density, 'exact')
            grid = cell_moments(c.polygon, c.generator, density, 'grid', resolution=h)
            worst = max(worst, math.dist(exact.centroid, grid.centroid))
        assert worst < h, (h, worst)


def test_paper_normalization_is_one_over_sigma_sqrt_2pi():
    density = density_from_config(GAUSSIAN)
    assert float(density(1.0, 1.0)) == pytest.approx(1.0 / (0.2 * math.sqrt(2 * math.pi)))


@pytest.mark.parametrize('name', ['gaussian', 'bimodal', 'full_cov'])
def test_gradient_12_matches_a_finite_difference_of_H(name):
    density = density_from_config(DENSITIES[name])
    rng = np.random.default_rng(11)
    pts = rng.uniform(0.1, 1.9, (10, 2))
    i, eps = 3, 1e-6
    cell = voronoi_cell(pts[i], np.delete(pts, i, 0), SQUARE)
    mom = cell_moments(cell.polygon, cell.generator, density)
    grad = -mom.mass * (np.asarray(mom.centroid) - pts[i])
    fd = np.zeros(2)
    for axis in range(2):
        plus, minus = pts.copy(), pts.copy()
        plus[i, axis] += eps
        minus[i, axis] -= eps
        fd[axis] = (coverage_frame(plus, SQUARE, density).H
                    - coverage_frame(minus, SQUARE, density).H) / (2 * eps)
    assert np.allclose(grad, fd, rtol=1e-5, atol=1e-10)


@pytest.mark.parametrize('config, field', [
    ({'type': 'gaussian_mixture', 'components': []}, 'density.components'),
    ({'type': 'gaussian_mixture', 'components': [{'mean': [1, 1], 'sigma': 0.0}]},
     'density.components[0].sigma'),
    ({'type': 'gaussian_mixture', 'components': [{'mean': [1, 1], 'sigma': -1}]},
     'density.components[0].sigma'),
    ({'type': 'gaussian_mixture', 'components': [{'mean': [1, float('nan')], 'sigma': 1}]},
     'density.components[0].mean[1]'),
    ({'type': 'gaussian_mixture', 'components': [{'mean': [1, 1], 'sigma': 0.2,
                                                  'weight': 0}]},
     'density.components[0].weight'),
    ({'type': 'gaussian_mixture', 'components': [{'mean': [1, 1],
                                                  'covariance': [[1, 2], [2, 1]]}]},
     'density.components[0].covariance'),
    ({'type': 'uniform', 'value': 0.0}, 'density.value'),
    ({'type': 'triangle'}, 'density.type'),
    ({'type': 'uniform', 'valu': 1.0}, 'density'),
])
def test_bad_densities_are_rejected_by_name(config, field):
    with pytest.raises(ValueError) as info:
        density_from_config(config)
    assert str(info.value).startswith(field)
