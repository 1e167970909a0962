"""The benchmarks run and write their tables (numbers are read by people, not asserted)."""

from __future__ import annotations

import csv
import math
import re
import subprocess
import sys
import time

import pytest

from ros_helpers import ROOT, executable, private_domain, ros_env


def test_coverage_bench_writes_every_table_it_was_asked_for(tmp_path):
    out = tmp_path / 'bench'
    report = tmp_path / 'docs' / 'performance.md'
    res = subprocess.run([str(executable('coverage')), 'bench', '--out', str(out), '--only',
                          '1,2,4', '--repeats', '1', '--transport-n', '3',
                          '--transport-rates', '20', '--transport-seconds', '2',
                          '--report', str(report)],
                         capture_output=True, text=True, timeout=300,
                         env=ros_env(private_domain()))
    assert res.returncode == 0, res.stderr
    for name in ('agent_step', 'accuracy', 'transport'):
        rows = list(csv.DictReader(open(out / f'{name}.csv')))
        assert rows, name
        assert (out / f'{name}.md').read_text().startswith('### ')
    steps = list(csv.DictReader(open(out / 'agent_step.csv')))
    assert {r['neighbours'] for r in steps} == {'5', '19', '49', '99'}
    assert all(float(r['median_ms']) > 0 for r in steps)
    transport = list(csv.DictReader(open(out / 'transport.csv')))
    # 3 peers each hear all 3 publishers at 20 Hz for 2 s: about 360 receptions, 180/s.
    assert all(100 < float(r['receptions_per_s']) < 250 for r in transport), transport
    # every peer shut down cleanly within its grace after giving its count
    assert all(r['slow_exits'] == '0' for r in transport), transport
    report = (out / 'bench.md').read_text()
    assert 'Ceiling' in report
    # The machine's capacity at the start and at the end, as numbers a reader can use.
    assert len(re.findall(r'Machine at the (?:start|end): \d+ cores, \d+\.\d+ effective',
                          report)) == 2, report
    # --report: a page rendered from the data copied beside it, nothing else; the command
    # that made it on top.
    from coverage_sim.tools.bench_report import render, report_text
    page = (tmp_path / 'docs' / 'performance.md').read_text()
    assert page == report_text(tmp_path / 'docs' / 'performance')
    assert 'coverage bench --out' in page and '--only 1,2,4' in page
    assert page.split('\n', 1)[1] != '' and render(out) == report
    assert sorted(p.name for p in (tmp_path / 'docs' / 'performance').glob('*.csv')) == \
        ['accuracy.csv', 'agent_step.csv', 'transport.csv']


def test_a_transport_peer_that_gives_no_count_is_named_at_its_deadline():
    from coverage_sim.tools.bench_system import TransportError, _read_counts
    talker = subprocess.Popen([sys.executable, '-c', 'print(7, 0.5, flush=True)'],
                              stdout=subprocess.PIPE, text=True)
    silent = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'],
                              stdout=subprocess.PIPE, text=True)
    mute = subprocess.Popen([sys.executable, '-c', 'pass'], stdout=subprocess.PIPE, text=True)
    try:
        assert _read_counts([talker], time.monotonic() + 20) == ['7 0.5\n']
        t0 = time.monotonic()
        with pytest.raises(TransportError, match=f'PID {silent.pid} printed no count'):
            _read_counts([silent], time.monotonic() + 1.0)
        assert time.monotonic() - t0 < 10      # at its deadline, not after the child's end
        with pytest.raises(TransportError, match=f'PID {mute.pid} ended without a count'):
            _read_counts([mute], time.monotonic() + 20)
    finally:
        for p in (talker, silent, mute):       # ended by their PIDs
            p.kill()
            p.wait()
            p.stdout.close()


def test_docs_performance_is_the_render_of_the_bench_data_beside_it():
    # docs/performance.md is generated (coverage bench --out DIR --report docs/performance.md):
    # nothing in it but what its data folder gives, the command that made it on top.
    from coverage_sim.tools.bench_report import REPORT_HEADING, report_text
    page = (ROOT / 'docs' / 'performance.md').read_text()
    assert page.startswith(REPORT_HEADING)
    assert page == report_text(ROOT / 'docs' / 'performance')
    assert 'coverage bench --out' in page


def test_the_machine_capacity_is_a_share_of_the_cores():
    from coverage_sim.tools.bench import machine_capacity
    c = machine_capacity(count=200_000, rounds=1)
    # What it promises, not what this machine gives at the moment: with the other test
    # worker busy while the lone loop ran and idle while the loops ran together, a machine of
    # 2 cores measured 3.59 effective cores (fresh clone 40).
    assert c['loop_alone_s'] > 0 and c['loops_together_s'] > 0
    assert c['effective_cores'] == c['cores'] * c['loop_alone_s'] / c['loops_together_s']
    assert 0 < c['cpu_share'] <= 1.05       # CPU over wall of one-threaded loops



def test_the_ab_table_runs_each_pair_side_by_side_and_says_what_b_changed(tmp_path):
    out = tmp_path / 'bench'
    res = subprocess.run([str(executable('coverage')), 'bench', '--out', str(out), '--only',
                          '9', '--ab-pairs', '1', '--ab-n', '3', '--ab-case', 's1_gaussian',
                          '--ab-duration', '4', '--ab', 'authentication=off',
                          '--ab-domain-b', str(private_domain()),
                          '--set', 'simulator.max_realtime_factor=2'],
                         capture_output=True, text=True, timeout=300,
                         env=ros_env(private_domain()))
    assert res.returncode == 0, res.stderr
    assert not (out / 'ab.failed.txt').exists()
    rows = {r['role']: r for r in csv.DictReader(open(out / 'ab.csv'))}
    assert set(rows) == {'agent', 'simulator', 'recorder', 'visualizer', 'runner', 'all'}
    for role, r in rows.items():
        a, b = float(r['A_cpu_ms_per_tick']), float(r['B_cpu_ms_per_tick'])
        # A process's CPU time comes in 10 ms steps (/proc, USER_HZ): the recorder of 3 robots
        # uses about 2 ms a tick, two steps over the 9 or so steady ticks of a 1-s run (it once
        # read 0 there), 13 over the 59 of a 4-s run. The runner and the visualizer (the
        # runner reads its 3 statuses a tick only when it needs them) may still read 0.
        # The runs are paced at 2x: unpaced, 3 robots ran the steady 3 s in well under a
        # second of wall time, and on a loaded machine (a fresh-clone run with two busy
        # loops beside) the recorder of B read 0 within that window while A's read 0.9.
        if role in ('runner', 'visualizer') and not (a > 0 and b > 0):
            assert a >= 0 and b >= 0 and math.isnan(float(r['ratio_median'])), r
            continue
        assert a > 0 and b > 0, r
        # one pair: its ratio is the median, the least and the largest
        assert float(r['ratio_min']) == float(r['ratio_median']) == float(r['ratio_max'])
        assert float(r['ratio_median']) == pytest.approx(b / a, rel=0.03), r
    text = (out / 'ab.md').read_text()
    assert 'B sets authentication=off' in text
    assert "The scenarios B ran differ from A's in: authentication." in text


@pytest.mark.slow
def test_the_realtime_table_reports_lateness_and_a_failing_table_ends_only_itself(tmp_path):
    out = tmp_path / 'bench'
    res = subprocess.run([str(executable('coverage')), 'bench', '--out', str(out), '--only',
                          '7', '--rt-sizes', '3:1', '--rt-duration', '2', '--transport-n', '3',
                          '--transport-rates', '20', '--transport-seconds', '2'],
                         capture_output=True, text=True, timeout=300,
                         env=ros_env(private_domain()))
    assert res.returncode == 0, res.stderr
    (row,) = list(csv.DictReader(open(out / 'realtime.csv')))
    assert row['N'] == '3' and float(row['real_time_factor']) > 0.5
    assert 0.0 < float(row['lateness_p50_ms']) <= float(row['lateness_p99_ms'])
    assert 0.0 <= float(row['within_one_period']) <= 1.0
    # Table 4 was measured first, in the same bench: the run's receptions are a share of it.
    (ceiling,) = [r for r in csv.DictReader(open(out / 'transport.csv'))
                  if r['executor'] == 'events']
    assert float(row['of_ceiling']) == pytest.approx(
        float(row['receptions_per_s']) / float(ceiling['receptions_per_s']))
    assert float(row['all_cpu_ms_tick']) > 0 and row['killed_at_stop'] == '0'
    bad = tmp_path / 'bad'
    res = subprocess.run([str(executable('coverage')), 'bench', '--out', str(bad), '--only',
                          '1,7', '--repeats', '1', '--rt-sizes', '0:1', '--transport-n', '3',
                          '--transport-rates', '20', '--transport-seconds', '1'],
                         capture_output=True, text=True, timeout=300,
                         env=ros_env(private_domain()))
    assert res.returncode == 0, res.stderr
    assert 'robots.count' in (bad / 'realtime.failed.txt').read_text()
    assert list(csv.DictReader(open(bad / 'agent_step.csv')))      # the others still written
    assert 'realtime: FAILED' in (bad / 'bench.md').read_text()


@pytest.mark.slow
def test_peer_table_checks_our_cells_and_says_whether_the_peer_ran(tmp_path):
    out = tmp_path / 'bench'
    res = subprocess.run([str(executable('coverage')), 'bench', '--out', str(out), '--only', '6',
                          '--repeats', '1', '--peer-sizes', '6,12', '--peer-check', '2'],
                         capture_output=True, text=True, timeout=300,
                         env=ros_env(private_domain()))
    assert res.returncode == 0, res.stderr
    rows = list(csv.DictReader(open(out / 'peer.csv')))
    assert [r['N'] for r in rows] == ['6', '12']
    for r in rows:
        assert r['cells_checked'] == '2'
        assert float(r['ours_max_rel_mass_err']) <= 1e-9
        assert float(r['ours_max_rel_centroid_err']) <= 1e-9
        assert float(r['ours_swarm_ms']) > 0
    text = (out / 'peer.md').read_text()
    absent = 'PEER ABSENT' in text
    assert absent == all(r['peer_ms'] == 'nan' for r in rows), text
