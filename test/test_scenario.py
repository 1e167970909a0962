"""Scenario files: every field with a bad value is an error naming that field."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import yaml

from coverage_agents.core.geometry import ConvexDomain
from coverage_sim.world.scenario import (
    ScenarioError,
    apply_override,
    load_scenario,
    packing_bound,
    random_safe_positions,
    resolve,
)
from ros_helpers import ROOT

BASE = yaml.safe_load((ROOT / 'config' / 'scenarios' / 's3_gaussian.yaml').read_text())

MISSING = ['duration', 'control_rate', 'domain', 'density', 'robots', 'domain.vertices',
           'robots.count', 'density.components[0].mean']

BAD = [
    # wrong type
    ('seed="one"', 'seed'), ('duration="long"', 'duration'), ('control_rate=[20]', 'control_rate'),
    ('robots.count=2.5', 'robots.count'), ('robot.mass="heavy"', 'robot.mass'),
    ('controller.avoidance=1', 'avoidance'), ('simulator.substeps=0.5', 'simulator.substeps'),
    ('name=3', 'name'), ('domain.vertices="square"', 'domain.vertices'),
    ('density.components="one"', 'density.components'),
    ('robots.positions="grid"', 'robots.positions'),
    # out of range
    ('duration=-1', 'duration'), ('control_rate=0', 'control_rate'), ('seed=-2', 'seed'),
    ('robots.count=0', 'robots.count'), ('robot.radius=0', 'robot.radius'),
    ('robot.inertia=-1', 'robot.inertia'), ('robot.wheel_radius=0', 'robot.wheel_radius'),
    ('robot.friction_v=-0.1', 'robot.friction_v'), ('controller.k_w=0', 'k_w'),
    ('controller.k_torque=-10', 'k_torque'), ('controller.grid_resolution=0', 'grid_resolution'),
    ('controller.v_max=-1', 'v_max'), ('controller.staleness=0', 'staleness'),
    ('controller.comm_range=-1', 'comm_range'), ('simulator.barrier_timeout=0',
                                                  'simulator.barrier_timeout'),
    ('simulator.realtime_factor=0', 'simulator.realtime_factor'),
    ('simulator.max_realtime_factor=-1', 'simulator.max_realtime_factor'),
    ('simulator.max_realtime_factor=.inf', 'simulator.max_realtime_factor'),
    ('network.drop_probability=1.0', 'network.drop_probability'),
    ('network.delay=-1', 'network.delay'), ('robots.clearance=-1', 'robots.clearance'),
    ('duration=.nan', 'duration'), ('robot.mass=.inf', 'robot.mass'),
    # unknown keys
    ('colour=1', 'colour'), ('robots.colour=1', 'robots.colour'), ('robot.colour=1',
                                                                    'robot.colour'),
    ('controller.colour=1', 'controller.colour'), ('simulator.colour=1', 'simulator.colour'),
    ('network.colour=1', 'network.colour'), ('domain.colour=1', 'domain.colour'),
    ('density.colour=1', 'density'), ('controller.robot_id=3', 'controller.robot_id'),
    ('controller.density_weights=[1]', 'controller.density_weights'),
    # relations and geometry
    ('controller.repulsion_radius=0.26', 'repulsion_radius'),
    ('controller.detection_radius=0.3', 'detection_radius'),
    ('robots.positions=[[1, 1], [1.1, 1]]', 'robots.positions'),
    ('robots.positions=[[1, 1], [3, 1]]', 'robots.positions[1]'),
    ('robots.positions=[[1, 1], [1.5, 1.5], [0.5, 0.5]]', 'robots.count'),
    ('robots.count=500', 'robots.count'),
    ('density.components=[{mean: [100, 100], sigma: 0.1}]', 'density'),
    ('domain.vertices=[[0, 0], [2, 0], [1, 0.5], [2, 2], [0, 2]]', 'domain.vertices'),
    ('domain.vertices=[[0, 0], [1, 1], [2, 2]]', 'domain.vertices'),
    ('domain.vertices=[[0, 0], [2, 2], [2, 0], [0, 2]]', 'domain.vertices'),
    ('density.components=[]', 'density.components'),
    ('density.components=[{mean: [1, 1], sigma: 0}]', 'density.components[0].sigma'),
    ('density.components=[{mean: [1, 1], sigma: 0.2, covariance: [[1, 0], [0, 1]]}]',
     'density.components[0]'),
    ('density.normalization=unit', 'density.normalization'),
    ('density.type=triangle', 'density.type'),
    ('controller.integration_method=monte_carlo', 'integration_method'),
    ('simulator.mode=fast', 'simulator.mode'),
]


def _delete(raw, dotted):
    node = raw
    parts = dotted.replace('[0]', '.0').split('.')
    for part in parts[:-1]:
        node = node[int(part)] if part.isdigit() else node[part]
    del node[parts[-1]]


@pytest.mark.parametrize('field', MISSING)
def test_a_missing_field_is_named(field):
    raw = copy.deepcopy(BASE)
    _delete(raw, field)
    with pytest.raises(ScenarioError) as info:
        resolve(raw)
    assert field.split('.')[-1].split('[')[0] in str(info.value)


@pytest.mark.parametrize('override, field', BAD)
def test_a_bad_value_is_an_error_naming_the_field(override, field):
    raw = copy.deepcopy(BASE)
    apply_override(raw, override)
    with pytest.raises(ScenarioError) as info:
        resolve(raw)
    assert field in str(info.value), str(info.value)


def test_the_six_paper_scenarios_are_valid_and_reproducible():
    for name in ('s1_gaussian', 's1_bimodal', 's2_gaussian', 's2_bimodal', 's3_gaussian',
                 's3_bimodal'):
        a = load_scenario(ROOT / 'config' / 'scenarios' / f'{name}.yaml')
        b = load_scenario(a.raw)            # the resolved scenario.yaml resolves to itself
        assert a.n_robots == 20 and (a.initial_poses == b.initial_poses).all()
        assert abs(a.initial_poses[:, 2] - 1.5707963267948966).max() == 0.0


@pytest.mark.parametrize('spacing', [0.1, 0.26, 0.5])
def test_the_packing_bound_holds_a_hexagonal_packing_and_too_many_robots_fail_at_once(spacing):
    # A bound below what fits would refuse a placement that exists; the densest packing of
    # the plane (hexagonal) must fit under it, and a count above it fails without drawing.
    domain = ConvexDomain.rectangle(2.0, 2.0)
    best = 0
    for shift in np.linspace(0.0, spacing, 5):
        ys = np.arange(shift, 2.0 + 1e-12, spacing * math.sqrt(3.0) / 2.0)
        best = max(best, sum(len(np.arange((k % 2) * spacing / 2.0, 2.0 + 1e-12, spacing))
                             for k in range(len(ys))))
    most = packing_bound(domain, spacing)
    assert best <= most < 1.5 * best
    with pytest.raises(ScenarioError, match=f'at most {most} centres'):   # not 'could not'
        random_safe_positions(domain, most + 1, 0.0, spacing, seed=1, attempts=10**9)
