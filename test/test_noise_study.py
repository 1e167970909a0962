"""``coverage noise-study``: what it compares, how it counts, and real reference runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from coverage_sim.tools import noise_study
from coverage_sim.tools.noise_study import main, noise_free, table


def _row(case: str, seed: int, **over: object) -> dict[str, object]:
    row: dict[str, object] = {
        'case': case, 'seed': seed, 'collisions': 0, 'boundary_exits': 0,
        'mse_final': 1e-3, 'converged_time_s': None, 'min_distance_over_2r': 1.02,
        'mean_abs_w_last_half': 0.01, 'v_sign_change_fraction_last_half': 0.01,
        'path_last_5s_max_m': 0.005, 'avoidance': 'barrier', 'mse_ratio': 1.0}
    row.update(over)
    return row


def test_the_noise_free_run_keeps_what_does_not_concern_sensing() -> None:
    noisy = ['sensing.position_noise=0.01', 'controller.position_noise=0.01',
             'controller.barrier_margin=0.02', 'duration=5']
    assert noise_free(noisy) == ['controller.barrier_margin=0.02', 'duration=5']


def test_the_table_counts_each_target_per_case() -> None:
    rows = [_row('a', 1), _row('a', 2, path_last_5s_max_m=0.03, mse_ratio=1.6),
            _row('a', 3, collisions=2, mean_abs_w_last_half=0.2),
            _row('b', 1, v_sign_change_fraction_last_half=0.06, mse_ratio=1.4,
                 measured={'position_rms_m': 0.01}, estimated={'position_rms_m': 0.002})]
    lines = table(rows).splitlines()
    a, b = lines[2].split(' | '), lines[3].split(' | ')
    assert a[2] == '2; 2/3'             # worst contacts; seeds without any
    assert a[7] == '1/3'                # only seed 1 settles
    assert a[8] == '1.6; 2/3'           # worst ratio; seeds within 1.5x
    assert a[10:] == ['-', '- |']       # exact measurements: no RMS to report
    assert b[7] == '0/1' and b[8] == '1.4; 1/1' and b[10] == '0.01'
    assert table(rows, mse_ratio=2.0).splitlines()[2].split(' | ')[8] == '1.6; 3/3'


def test_exact_measurements_reproduce_the_noise_free_run(tmp_path: Path) -> None:
    args = ['--case', 's3_gaussian_barrier', '--seeds', '1', '--noise', 'none',
            '--set', 'duration=2.0', '--out', str(tmp_path)]
    assert main(args) == 0
    row, = json.loads((tmp_path / 'rows.json').read_text())
    assert row['mse_ratio'] == 1.0 and 'measured' not in row
    cache = json.loads((tmp_path / 'noise_free.json').read_text())
    assert list(cache) == ['s3_gaussian_barrier/1/duration=2.0']


def test_a_margin_costs_coverage_against_the_shipped_scenario(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]
                                                               ) -> None:
    args = ['--case', 's3_gaussian_barrier', '--seeds', '1', '--noise', 'none',
            '--baseline', 'shipped', '--set', 'controller.barrier_margin=0.03',
            '--out', str(tmp_path)]
    assert main(args) == 0
    row, = json.loads((tmp_path / 'rows.json').read_text())
    # robots kept 3 cm apart instead of 1 cm stand farther from their centroids
    assert row['mse_ratio'] > 1.1 and row['collisions'] == 0
    assert list(json.loads((tmp_path / 'noise_free.json').read_text())) == \
        ['s3_gaussian_barrier/1']
    assert 'against the scenarios as shipped' in capsys.readouterr().out


def test_an_invalid_override_exits_before_any_run(capsys: pytest.CaptureFixture[str],
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    def no_run(*args: object, **kwargs: object) -> None:
        raise AssertionError('study ran')

    monkeypatch.setattr(noise_study, 'study', no_run)
    assert main(['--case', 's3_gaussian', '--set', 'sensing.position_noise=-1']) == 2
    assert 'invalid scenario' in capsys.readouterr().err
