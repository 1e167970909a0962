"""Densities that change on the ROS 2 graph: real processes, real DDS, real bags.

A lockstep run with a density schedule (and a moving density) equals the reference engine
while a foreign node sends densities no robot can use; a real-time run takes a density sent
by ``coverage density publish`` into every agent.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from coverage_msgs.msg import Density, GaussianComponent

from coverage_agents.messages.auth import Signer, load_key, new_key
from coverage_agents.nodes.ros_common import DENSITY_QOS
from coverage_sim.record.analysis import read_bag
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import load_scenario
from ros_helpers import ROOT, GraphNode, coverage, executable, private_domain, ros_env

pytestmark = pytest.mark.ros
S1 = str(ROOT / 'config' / 'scenarios' / 's1_gaussian.yaml')
BIMODAL = ('{type: gaussian_mixture, normalization: paper, components: ['
           '{mean: [0.3333333333333333, 0.3333333333333333], sigma: 0.18}, '
           '{mean: [1.6666666666666667, 1.6666666666666667], sigma: 0.18}]}')
MOVING = ('{type: gaussian_mixture, components: [{mean: [0.6, 1.4], sigma: 0.25, '
          'velocity: [0.15, -0.1]}, {weight: 0.5, mean: [1.5, 0.5], '
          'covariance: [[0.09, 0.04], [0.04, 0.03]]}]}')


def bad_density(kind: str) -> Density:
    """A density the agents must refuse: a NaN mean, another frame, no mass in the domain,
    a covariance that is not positive definite; or a plausible one (a Gaussian in a corner),
    which only its signature can refuse.
    """
    msg = Density()
    msg.header.frame_id = 'map' if kind == 'frame' else 'world'
    comp = GaussianComponent(weight=1.0, covariance=[0.04, 0.0, 0.0, 0.04])
    comp.mean.x, comp.mean.y = {'nan': (math.nan, 1.0), 'mass': (4.5, 1.0),
                                'plausible': (0.2, 1.8)}.get(kind, (1.0, 1.0))
    if kind == 'covariance':
        comp.covariance = [0.04, 0.05, 0.05, 0.04]
    msg.components = [comp]
    return msg


def test_a_lockstep_run_with_changing_densities_equals_the_reference(tmp_path):
    out = tmp_path / 'run'
    domain = private_domain()
    schedule = f'density_schedule=[{{t: 1.0, density: {BIMODAL}}}, {{t: 2.0, density: {MOVING}}}]'
    cmd = [str(executable('coverage')), 'run', S1, '--out', str(out), '--no-progress',
           '--seed', '2', '--set', 'robots.count=4', '--duration', '3', '--set', schedule,
           '--set', 'controller.density_feedforward=true', '--robots-per-process', '2']
    proc = subprocess.Popen(cmd, env=ros_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        with GraphNode(domain, 'foreign_density') as graph:
            pub = graph.node.create_publisher(Density, '/coverage/density', DENSITY_QOS)
            # Two agent containers, the recorder and the visualizer read densities.
            assert graph.wait_for(lambda: graph.matched_readers(pub) >= 4, 60.0)
            # Signed with the run's key (a leaked key, or an operator's mistake): refused for
            # what they say. Plausible but unsigned, or signed with another key: refused for
            # that, and the swarm goes on as the reference engine has it.
            team, other = Signer(load_key(out / 'team.key')), Signer(new_key('other', 0, 3))
            for kind, signer in (('nan', team), ('frame', team), ('mass', team),
                                 ('covariance', team), ('plausible', Signer(None)),
                                 ('plausible', other)):
                pub.publish(signer.density(bad_density(kind)))
                deadline = time.monotonic() + 10.0
                while not pub.wait_for_all_acked() and time.monotonic() < deadline:
                    graph.spin(0.05)
        output = proc.communicate(timeout=300)[0].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, output
    data = read_bag(out / 'bag')
    ref = simulate(load_scenario(out / 'scenario.yaml'), ticks=len(data.t) - 1)
    assert np.abs(data.states - ref.states).max() < 1e-9
    summary = json.loads((out / 'summary.json').read_text())
    assert [s['t_s'] for s in summary['density_switches']] == [1.0, 2.0]
    assert summary['density_switches'][1]['moving']
    # Every agent integrated each density from the tick of its stamp on, none before.
    for took in summary['density_adoption']:
        assert (took['agents'], took['earliest_ticks_after'], took['latest_ticks_after']) == \
            (4, 0, 0), took
    # The refused densities: counted by the analysis and by every agent, with the reason.
    reasons = summary['rejected_reasons']['/coverage/density']
    assert len(reasons) == 6, reasons
    logs = ''.join(p.read_text() for p in (out / 'logs').glob('agents_*.log'))
    for reason in ('non-finite', "frame 'map' is not the world frame", 'no mass inside',
                   'not positive definite', 'unsigned', 'wrong tag'):
        assert reason in logs
        assert any(reason in r for r in reasons)


def test_a_lockstep_run_with_the_centroid_feedforward_equals_the_reference(tmp_path):
    # One agent process per robot, each with the feed-forward of its centroid's motion (from
    # its own and its neighbours' states of the step): the same as the reference engine's
    # cores, tick for tick, before and after a switch.
    out = tmp_path / 'run'
    cmd = [str(executable('coverage')), 'run', str(ROOT / 'config' / 'scenarios' /
                                                     's1_switch.yaml'),
           '--out', str(out), '--no-progress', '--seed', '3', '--set', 'robots.count=4',
           '--duration', '2', '--set', f'density_schedule=[{{t: 1.0, density: {BIMODAL}}}]',
           '--set', 'controller.centroid_feedforward=true', '--set', 'controller.v_max=1.6']
    proc = subprocess.run(cmd, env=ros_env(private_domain()), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stdout.decode()
    scenario = load_scenario(out / 'scenario.yaml')
    assert scenario.agent_parameters['centroid_feedforward'] is True
    data = read_bag(out / 'bag')
    ref = simulate(scenario, ticks=len(data.t) - 1)
    assert len(data.t) == 41
    assert np.abs(data.states - ref.states).max() < 1e-9
    plain = simulate(load_scenario(out / 'scenario.yaml',
                                   ['controller.centroid_feedforward=false']),
                     ticks=len(data.t) - 1)
    assert np.abs(data.states - plain.states).max() > 1e-3     # the option did something


def test_a_density_sent_by_hand_reaches_every_agent_of_a_real_time_run(tmp_path):
    # The run ends when the test says so, not at a set time: `coverage density publish` takes
    # seconds to start, match the readers and hear the clock, and more on a loaded machine
    # (in CI a density sent into an 8 s run came after its end). Its exit means every reader
    # acknowledged the density and it then lingered its keep-alive (5 s), ticks past its stamp.
    out = tmp_path / 'rt'
    domain = private_domain()
    density = tmp_path / 'bimodal.yaml'
    density.write_text(BIMODAL + '\n')
    cmd = [str(executable('coverage')), 'run', S1, '--out', str(out), '--no-progress',
           '--seed', '4', '--set', 'robots.count=5', '--duration', '120', '--mode', 'realtime']
    proc = subprocess.Popen(cmd, env=ros_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        log = out / 'logs' / 'simulator.log'
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and 'every agent is connected' not in (
                log.read_text() if log.exists() else ''):
            time.sleep(0.1)
        time.sleep(3.0)      # the swarm covers the Gaussian for a few seconds first
        sent = coverage(['density', 'publish', str(density), '--scenario', S1,
                         '--key', str(out / 'team.key')], domain, 60)
        proc.send_signal(signal.SIGINT)
        output = proc.communicate(timeout=300)[0].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert sent.returncode == 0, sent.stdout + sent.stderr
    assert 'sim time (/clock)' in sent.stdout and 'ros2 topic pub' in sent.stdout
    # Stamped one second ahead of the swarm's clock (the default --in): in force at the same
    # tick in every agent that has it by then.
    stamp, now = map(float, re.search(r'stamp ([\d.]+) s \(sim time \(/clock\) ([\d.]+) s\)',
                                      sent.stdout).groups())
    assert stamp - now == pytest.approx(1.0, abs=1e-6), sent.stdout
    assert f'signed with {out / "team.key"}' in sent.stdout
    # 5 agents, the recorder and the visualizer read it. It is sent once the readers the graph
    # shows are matched, and a new participant may not see every one yet (it saw 5 of 7 for
    # a second beside a busy loop and a second test): the others match during the writer's
    # keep-alive and get it then (transient local). That every agent used it and the bag has
    # it is checked below.
    readers = int(re.search(r'sent to (\d+) reader\(s\)', sent.stdout).group(1))
    assert 1 <= readers <= 7, sent.stdout
    assert proc.returncode == 130 and 'interrupted' in output, output   # (the SIGINT)
    summary = json.loads((out / 'summary.json').read_text())
    (switch,) = summary['density_switches']
    assert 1.0 < switch['t_s'] < summary['sim_time_s'] - 1.0 and len(switch['means']) == 2
    took = summary['density_adoption'][0]
    assert took['agents'] == took['of'] == 5, took
    assert '/coverage/density' not in summary.get('rejected_reasons', {}), summary
    data = read_bag(out / 'bag')
    assert data.densities is not None and len(data.densities) == 1


def test_a_density_is_not_sent_with_the_system_time_where_a_clock_is_silent(tmp_path):
    # A density stamped with the system time where the swarm runs on /clock is 60 s ahead of
    # every agent's clock, and refused. Where the graph shows a publisher of /clock, the
    # sender waits for its sample (a loaded machine took more than the second it once
    # waited) and, without one, sends nothing.
    from rosgraph_msgs.msg import Clock
    domain = private_domain()
    density = tmp_path / 'bimodal.yaml'
    density.write_text(BIMODAL + '\n')
    with GraphNode(domain, 'silent_clock') as graph:
        graph.node.create_publisher(Clock, '/clock', 1)
        graph.node.create_subscription(Density, '/coverage/density', lambda m: None,
                                       DENSITY_QOS)
        started = time.monotonic()
        sent = coverage(['density', 'publish', str(density), '--timeout', '4',
                         '--keep-alive', '0'], domain, 60)
        took = time.monotonic() - started
    assert sent.returncode == 1, sent.stdout + sent.stderr
    assert '/clock has a publisher but no sample of it came within 4.0 s' in sent.stderr
    assert 'sent to' not in sent.stdout and took >= 4.0


def test_without_a_clock_on_the_graph_a_density_is_stamped_with_the_system_time(tmp_path):
    # A real robot's swarm has no /clock: the sender takes the system time, but only once the
    # graph has stayed the same for DISCOVERY_PERIOD (a loaded machine had shown it 6 of 22
    # readers and not yet the simulator after a second, and the density went out with the
    # system time, 60 s ahead of every agent's sim clock).
    from coverage_agents.nodes.ros_common import DISCOVERY_PERIOD
    domain = private_domain()
    density = tmp_path / 'bimodal.yaml'
    density.write_text(BIMODAL + '\n')
    with GraphNode(domain, 'robot_without_clock') as graph:
        graph.node.create_subscription(Density, '/coverage/density', lambda m: None,
                                       DENSITY_QOS)
        started = time.time()
        sent = coverage(['density', 'publish', str(density), '--keep-alive', '0'], domain, 60)
        took = time.time() - started
    assert sent.returncode == 0, sent.stdout + sent.stderr
    stamp, now = map(float, re.search(r'stamp ([\d.]+) s \(system time ([\d.]+) s\)',
                                      sent.stdout).groups())
    assert stamp - now == pytest.approx(1.0, abs=1e-6)
    assert started < now < started + took and took >= DISCOVERY_PERIOD
