"""Analysis of bags: metrics equal the reference's, truncated bags still give results,
figures and the reproduction report exist, missing topics are named."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from coverage_sim.record.analysis import BagError, compute_metrics, read_bag
from coverage_sim.tools.report import analyze
from coverage_sim.tools.reproduce import CASES, README_BEGIN, README_END, reproduce
from coverage_sim.world.reference import simulate
from coverage_sim.world.scenario import load_scenario
from ros_helpers import ROOT, coverage, executable, private_domain, scenario_only_bag

S1 = ROOT / 'config' / 'scenarios' / 's1_bimodal.yaml'
PNG = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp('analysis') / 'run'
    res = coverage(['run', str(S1), '--out', str(out), '--no-progress', '--seed', '2',
                    '--set', 'robots.count=4', '--duration', '6'], private_domain())
    assert res.returncode == 0, res.stdout + res.stderr
    return out


def copy_bag(source, target, transform):
    """A copy of the bag ``source`` at ``target``, each message's bytes replaced by
    ``transform(topic, msgtype, raw)`` (None: left out).
    """
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    with Reader(source) as reader, \
            Writer(target, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        out = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                           rihs01=c.digest, serialization_format='cdr',
                                           offered_qos_profiles=c.ext.offered_qos_profiles)
               for c in reader.connections}
        for conn, stamp, raw in reader.messages():
            raw = transform(conn.topic, conn.msgtype, raw)
            if raw is not None:
                writer.write(out[conn.id], stamp, raw)


@pytest.mark.ros
def test_metrics_from_the_bag_equal_the_reference_simulation(recorded):
    data = read_bag(recorded)
    metrics = compute_metrics(data)
    ref = simulate(load_scenario(recorded / 'scenario.yaml'), ticks=len(data.t) - 1)
    assert np.allclose(metrics.H, ref.H, rtol=1e-9, atol=0)
    assert np.allclose(metrics.mse, ref.mse, rtol=1e-9, atol=1e-15)
    assert np.allclose(metrics.min_distance, ref.min_distance, rtol=1e-9)
    assert int(metrics.collisions[-1]) == ref.collisions
    summary = json.loads((recorded / 'summary.json').read_text())
    assert summary['H_final'] == pytest.approx(float(ref.H[-1]), rel=1e-9)
    # every contact described: which pair, from when, how deep (scenario 1 has no avoidance)
    events = summary['contact_events']
    assert len(events) == min(summary['collisions'], 20)
    for e in events:
        i, j = e['robots']
        assert 0 <= i < j < 4 and 0.0 <= e['t_s'] <= 6.0
        assert e['min_distance_m'] < 2 * 0.08
        assert e['end_s'] is None or e['end_s'] > e['t_s']


def test_contacts_are_described_by_pair_time_and_depth():
    """A pair that touches, separates and touches again is two contacts, each with its start,
    end and smallest centre distance; a pair still touching at the end has no end.
    """
    from coverage_agents.core.geometry import ConvexDomain
    from coverage_sim.world.metrics import ContactCounter
    counter = ContactCounter(np.full(3, 0.1), ConvexDomain([(0, 0), (4, 0), (4, 4), (0, 4)]))
    far = [[1.0, 1.0], [2.0, 1.0], [3.0, 3.0]]
    for t, gap in enumerate([0.5, 0.19, 0.15, 0.18, 0.3, 0.1, 0.12]):
        xy = np.array(far)
        xy[1, 0] = 1.0 + gap                  # robot 1 at ``gap`` from robot 0
        counter.update(xy, float(t))
    assert counter.collisions == 2
    first, second = counter.events
    assert (first.pair, first.start, first.end) == ((0, 1), 1.0, 4.0)
    assert first.min_distance == pytest.approx(0.15)
    assert (second.pair, second.start, second.end) == ((0, 1), 5.0, None)
    assert second.min_distance == pytest.approx(0.1)


@pytest.mark.ros
def test_coverage_analyze_writes_summary_metrics_and_figures(recorded, tmp_path):
    out = tmp_path / 'ana'
    res = subprocess.run([str(executable('coverage')), 'analyze', str(recorded), '--out',
                          str(out)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    rows = np.loadtxt(out / 'metrics.csv', delimiter=',', skiprows=1)
    assert rows.shape == (121, 9)
    assert (out / 'metrics.csv').read_text().startswith('t_s,H,mse_m2,min_distance_m,')
    for name in ('panels', 'a_initial', 'b_density', 'c_trajectories', 'd_mse', 'H',
                 'min_distance', 'torques_velocities'):
        png = (out / 'figures' / f'{name}.png').read_bytes()
        assert png.startswith(PNG) and len(png) > 10_000, name


@pytest.mark.ros
def test_a_bag_cut_off_mid_file_is_analysed_up_to_its_end(tmp_path):
    # In real time, so that the run lasts several flush periods of the recorder (a lockstep
    # run of 4 robots finishes its 6 s within about one wall second).
    recorded = tmp_path / 'rt'
    res = coverage(['run', str(S1), '--out', str(recorded), '--no-progress', '--seed', '2',
                    '--set', 'robots.count=4', '--duration', '4', '--mode', 'realtime'],
                   private_domain())
    assert res.returncode == 0, res.stdout + res.stderr
    bag = tmp_path / 'cut'
    shutil.copytree(recorded / 'bag', bag)
    (bag / 'metadata.yaml').unlink()
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * 0.6)])
    full = read_bag(recorded)
    cut = read_bag(bag)
    assert cut.warnings and 'not closed' in cut.warnings[0]
    # The recorder flushes a chunk every second, so the first 60 % of the file holds whole
    # chunks with ticks in them, and the cut one is dropped.
    assert 0 < len(cut.t) < len(full.t)
    assert np.array_equal(cut.states, full.states[:len(cut.t)])
    result = analyze(bag, tmp_path / 'cut_out', figures=True)
    assert result['ticks'] == len(cut.t) and result['warnings']
    assert (tmp_path / 'cut_out' / 'figures' / 'panels.png').is_file()


@pytest.mark.ros
def test_a_bag_that_misses_the_start_of_its_run_says_so(recorded, tmp_path):
    # A copy of the run's bag without the odometry of its first 13 ticks (as a recorder that
    # matched the simulator late would have it): analysed from tick 13, and told.
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    late = tmp_path / 'late'

    def early_odometry_left_out(topic, msgtype, raw):
        if topic.endswith('/odom'):
            header = store.deserialize_cdr(raw, msgtype).header.stamp
            if header.sec + 1e-9 * header.nanosec < 0.64:
                return None
        return raw

    copy_bag(recorded / 'bag', late, early_odometry_left_out)
    full, cut = read_bag(recorded), read_bag(late)
    assert cut.t[0] == pytest.approx(0.65) and len(cut.t) == len(full.t) - 13
    assert np.array_equal(cut.states, full.states[13:])
    assert any('misses the start of the run' in w and 'tick 13 (t = 0.65 s)' in w
               for w in cut.warnings), cut.warnings
    assert not any('misses the start' in w for w in full.warnings)


@pytest.mark.ros
def test_a_bag_signed_with_the_tags_of_version_1_is_read_alike(recorded, tmp_path):
    # A copy of the run's bag whose states, statuses and wheel torques carry version-1 tags
    # (their fields packed, not their bytes), as a bag recorded before version 2 has them:
    # every sample is still taken, and the run reads the same; one state changed after
    # signing is refused.
    from coverage_agents.messages import auth
    from coverage_agents.messages.wire import (
        decode_agent_state,
        decode_status,
        decode_wheel_torques,
    )
    key = auth.load_key(recorded / 'team.key')
    old = tmp_path / 'old'
    resigned = {'state': 0, 'status': 0, 'torques': 0}
    forged = 0

    def v1(topic, msgtype, raw):
        nonlocal forged
        if topic == '/coverage/agent_states':
            m = decode_agent_state(raw)
            tag = key.tag(auth.STATE_V1, m.robot_id, m.sequence, auth.state_body_of(m))
            resigned['state'] += 1
        elif topic == '/coverage/status':
            m = decode_status(raw)
            tag = key.tag(auth.STATUS_V1, m.robot_id, m.sequence, auth.status_body_of(m))
            resigned['status'] += 1
        elif topic.endswith('/wheel_torques'):
            m = decode_wheel_torques(raw)
            robot = int(topic.split('/')[1].removeprefix('robot_'))
            tag = key.tag(auth.TORQUES_V1, robot, m.sequence, auth.torques_body_of(m))
            resigned['torques'] += 1
        else:
            return raw
        assert raw[-16:] != tag
        raw = raw[:-16] + tag
        if topic == '/coverage/agent_states' and m.robot_id == 1 and m.tick == 50:
            moved = bytearray(raw)       # x changed after signing
            moved[-24 - 8 * 7] ^= 0x10
            raw, forged = bytes(moved), forged + 1
        return raw

    copy_bag(recorded / 'bag', old, v1)
    assert min(resigned.values()) > 100 and forged == 1
    now, then = read_bag(recorded, key=key), read_bag(old, key=key)
    assert now.rejected == {}
    assert then.rejected == {'/coverage/agent_states': {'wrong tag': 1}}
    assert then.states_accepted == now.states_accepted - 1
    assert np.array_equal(then.states, now.states)
    assert np.array_equal(then.torques, now.torques, equal_nan=True)


def test_a_bag_without_odometry_names_the_missing_topics(tmp_path):
    bag = scenario_only_bag(tmp_path / 'bag', load_scenario(S1, ['robots.count=2']).raw)
    with pytest.raises(BagError, match=r"missing topics \['/robot_0/odom', '/robot_1/odom'\]"):
        read_bag(bag)


@pytest.mark.slow
def test_reproduce_report_has_every_case_and_its_figures(tmp_path):
    readme = tmp_path / 'docs' / 'reproduction.md'
    readme.parent.mkdir()
    readme.write_text('# Reproduction\n\nintro\n')
    report = reproduce(tmp_path / 'rep', seeds=2, engine='reference',
                       overrides=['duration=1', 'robots.count=4'], readme=readme, jobs=2)
    text = report.read_text()
    for case in CASES:
        assert f'| {case} |' in text
        png = (tmp_path / 'rep' / case / 'figures' / 'panels.png').read_bytes()
        assert png.startswith(PNG)
    assert '± ' in text    # two seeds: mean and spread
    # coverage and motion tables (header + a row per case), the side-by-side table (header +
    # potential and barrier for both examples) and the two figure pairs (header + 2 rows)
    rows = (tmp_path / 'rep' / 'report.html').read_text().count('<tr>')
    assert rows == 2 * (1 + len(CASES)) + (1 + 4) + 2 * 3
    assert text.count('<img') == 0 and '| s3_bimodal | barrier |' in text
    body = readme.read_text()
    assert README_BEGIN in body and README_END in body and '| s3_bimodal |' in body
    assert (tmp_path / 'docs' / 's3_bimodal_panels.png').is_file()
    assert '](s3_bimodal_panels.png)' in body and 'intro' in body   # linked beside the page
    reproduce(tmp_path / 'rep', seeds=1, engine='reference', cases=CASES[:1],
              overrides=['duration=1', 'robots.count=4'], readme=readme)
    assert readme.read_text().count(README_BEGIN) == 1   # rewritten, not appended
    with pytest.raises(ValueError, match='reference engine'):
        reproduce(tmp_path / 'ros', engine='ros', jobs=2)


def test_the_readme_shows_the_generated_figure_and_table():
    text = (ROOT / 'docs' / 'reproduction.md').read_text()
    assert README_BEGIN in text and README_END in text
    section = text[text.index(README_BEGIN):text.index(README_END)]
    assert 'coverage reproduce' in section
    for case in CASES:
        assert f'| {case} |' in section
    assert (ROOT / 'docs' / 's3_bimodal_panels.png').read_bytes().startswith(PNG)


def test_the_readme_reproduction_section_is_what_the_code_gives_today(tmp_path):
    """The README's generated numbers, regenerated with the reference engine (it gives the
    lockstep graph's trajectories); run `coverage reproduce --readme README.md` after a
    change that moves them."""
    from coverage_sim.tools.reproduce import readme_numbers, readme_section, run_cases
    # Two cases at a time (pure Python, one core each): 23 s -> about 13 s on two cores.
    results = run_cases(CASES, ROOT / 'config' / 'scenarios', tmp_path, 1, 'reference', [],
                        figures=False, jobs=2)
    fresh = readme_numbers(readme_section(results, 'coverage reproduce'))
    current = readme_numbers((ROOT / 'docs' / 'reproduction.md').read_text())
    assert current == fresh, '\n'.join(
        f'README: {a}\ntoday:  {b}' for a, b in zip(current, fresh, strict=False) if a != b)


@pytest.mark.ros
def test_analysing_a_run_again_keeps_what_the_run_measured(recorded, tmp_path):
    again = tmp_path / 'again'
    shutil.copytree(recorded, again)
    before = json.loads((again / 'summary.json').read_text())
    result = analyze(again, again)
    assert before['real_time_factor'] is not None
    for key in ('real_time_factor', 'wall_time_s', 'processes', 'bag_closed'):
        assert result[key] == before[key], key
    assert json.loads((again / 'summary.json').read_text())['wall_time_s'] == \
        before['wall_time_s']


def test_the_lateness_of_commands_is_told_per_second_and_after_the_start():
    from coverage_sim.record.analysis import START_UP_S, lateness_summary
    assert lateness_summary([]) == {} and lateness_summary([(0.0, 0, 0)]) == {}
    # 4 robots at 20 Hz, as the simulator counts: a status expects the commands of its own
    # tick (but the last one's: the simulator ends), which come before the next one, within
    # one period but for the late ones: 10 in the first second, 2 at t = 3.5 s
    late_ticks = {2: 4, 3: 4, 4: 2, 70: 2}
    series = []
    within = 0
    for tick in range(121):
        if tick:
            within += 4 - late_ticks.get(tick - 1, 0)
        series.append((tick / 20, 4 * min(tick + 1, 120), within))
    out = lateness_summary(series)
    assert out['commands_late_by_second'] == [10, 0, 0, 2, 0, 0, 0]
    assert out['within_one_period'] == (480 - 12) / 480
    # from 3 s on: the commands due from tick 60 on, of which 2 late
    assert START_UP_S == 3.0
    assert out['within_one_period_from_start_up'] == (240 - 2) / 240
    assert lateness_summary(series[:50])['within_one_period_from_start_up'] is None


def test_a_real_time_run_that_did_not_keep_up_says_so_and_what_lowers_the_cost():
    from coverage_sim.tools.runner import KEPT_UP, lateness_report
    run = {'mode': 'realtime', 'within_one_period': 0.62,
           'within_one_period_from_start_up': 0.7, 'robots_per_process': 1}
    told, warning = lateness_report(run)
    assert '62.0 % of the commands came within one period (70.0 % from t = 3 s)' in told
    assert 'WARNING' in warning and '--robots-per-process' in warning
    # in container mode it does not advise container mode
    assert '--robots-per-process' not in lateness_report({**run, 'robots_per_process': 10})[1]
    # a start that is late but recovers is told, not warned about (the share after it counts)
    kept = {**run, 'within_one_period': 0.9, 'within_one_period_from_start_up': KEPT_UP}
    assert [line for line in lateness_report(kept) if 'WARNING' in line] == []
    assert len(lateness_report({**kept, 'within_one_period_from_start_up': None})) == 2
    # lockstep has no late command; nothing is said
    assert lateness_report({**run, 'mode': 'lockstep'}) == []


def test_a_run_whose_robot_drove_past_its_speed_limit_says_so():
    from coverage_sim.tools.runner import SPEED_SLACK, speed_report
    # the real-time run whose late stop drove a robot at 0.40 m/s with v_max 0.2
    warning, = speed_report({'max_abs_v': 0.403}, 0.2)
    assert 'WARNING' in warning and '0.403 m/s, 2.02 times its v_max of 0.2 m/s' in warning
    # tracking on a noisy estimate overshoots by a few per cent: not warned about
    assert speed_report({'max_abs_v': 0.216}, 0.2) == []
    assert speed_report({'max_abs_v': 0.2 * (1 + SPEED_SLACK)}, 0.2) == []
    # no limit, or nothing measured: nothing to say
    assert speed_report({'max_abs_v': 3.0}, 0.0) == []
    assert speed_report({}, 0.2) == []
