"""Benchmark of one agent step (cell + centroid + control law), no ROS: ``make bench-core``.

Prints, for 5, 19 and 99 neighbours and each integration method, the median time of
:meth:`AgentCore.step` over random configurations of the paper's bimodal density, and the
method's mean centroid error against the exact method (so 0 for the exact method itself;
its own error against adaptive 2-D quadrature, <= 1e-9 relative, is checked in
test_integration.py). The last line reads ``agent_step_ms_k19 <median ms, exact>``.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from coverage_agents.core.agent_core import AgentCore
from coverage_agents.core.config import agent_config
from coverage_agents.core.integration import cell_moments
from coverage_agents.core.state import RobotState

BIMODAL = {'density_weights': [1.0, 1.0], 'density_means': [1 / 3, 1 / 3, 5 / 3, 5 / 3],
           'density_sigmas': [0.18, 0.18]}


def bench(neighbours: int, method: str, repeats: int = 300, seed: int = 0) -> tuple[float,
                                                                                    float]:
    """(median step time [ms], mean centroid error [m]) with ``neighbours`` neighbours."""
    rng = np.random.default_rng(seed)
    cfg = agent_config({**BIMODAL, 'integration_method': method, 'grid_resolution': 0.01,
                        'avoidance': True, 'radius': 0.01})
    exact_cfg = agent_config({**BIMODAL, 'radius': 0.01})
    times, errors = [], []
    for k in range(repeats):
        pts = rng.uniform(0.0, 2.0, (neighbours + 1, 2))
        states = [RobotState(i, float(x), float(y), 0.5, radius=0.01, stamp=0.0)
                  for i, (x, y) in enumerate(pts)]
        core = AgentCore(cfg)
        t0 = time.perf_counter()
        res = core.step(states[0], states[1:], 0.0)
        times.append(time.perf_counter() - t0)
        if k < 50:
            ref = cell_moments(res.cell.polygon, res.cell.generator, exact_cfg.density, 'exact')
            if ref.centroid is not None:
                errors.append(math.dist(ref.centroid, res.target))
    return 1e3 * statistics.median(times), statistics.fmean(errors)


def main() -> None:
    """Print the table and the summary line."""
    print(f'{"neighbours":>10} {"method":>6} {"median_ms":>10} {"centroid_err_m":>15}')
    k19 = math.nan
    for n in (5, 19, 99):
        for method in ('exact', 'grid'):
            ms, err = bench(n, method)
            print(f'{n:>10} {method:>6} {ms:>10.4f} {err:>15.3e}')
            if n == 19 and method == 'exact':
                k19 = ms
    print(f'agent_step_ms_k19 {k19:.4f}')


if __name__ == '__main__':
    main()
