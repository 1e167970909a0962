"""``coverage noise-study``: the swarm under noisy, late and lost measurements, over seeds.

Each case (a scenario of config/scenarios/) runs with the reference engine for seeds 1..K
twice: without the sensing model (the truth, as before) and with it (``--noise`` and ``--set
sensing.KEY=VALUE``), by the controller that copes (its estimator, margins and hysteresis:
the default, its sensor model set from the sensing block) or by the one that trusts its
measurements (``--controller trusting``: the controller's noise model 0). Every metric is of
the true states. The table says per case the worst seed of each quantity and on how many
seeds each target holds:

* 0 contacts of the bodies and 0 boundary exits;
* settled: mean |w| over the last half <= W_MAX, worst path in the last 5 s <= PATH_MAX,
  v changes sign on <= SIGN_MAX of the ticks of the last half;
* the final MSE within ``--mse-ratio`` of the run without noise of the same seed;
* for cases without avoidance (S1, S2): MSE < 1e-4 m^2 within CONVERGE_S.

``--noise none`` runs with exact measurements, so that a ``--set`` alone is what differs;
``--baseline shipped`` compares with the scenarios as shipped instead of with the same
overrides without noise: ``--noise none --baseline shipped --set controller.barrier_margin=M``
says what keeping robots M apart costs in coverage, with no noise at all.

``python -m coverage_sim.tools.noise_study --case s3_bimodal --seeds 50 --jobs 2``
"""

from __future__ import annotations

import argparse
import json
import sys
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

from coverage_sim import ROOT
from coverage_sim.world.metrics import converged_time, motion_quality
from coverage_sim.world.scenario import SENSOR_MODEL_KEYS, ScenarioError, load_scenario

SCENARIOS = ROOT / 'config' / 'scenarios'
CASES = ('s3_gaussian', 's3_bimodal', 's3_gaussian_barrier', 's3_bimodal_barrier')
#: Sensing presets: mocap-grade, the issue's target (lidar-grade, late, lossy), UWB-grade.
NOISE = {
    'none': {},
    'mocap': {'position_noise': 0.002, 'heading_noise': 0.005},
    'target': {'position_noise': 0.01, 'heading_noise': 0.02, 'velocity_noise': 0.01,
               'yaw_rate_noise': 0.05, 'latency': 0.05, 'dropout': 0.05},
    'uwb': {'position_noise': 0.03, 'heading_noise': 0.02, 'velocity_noise': 0.01,
            'yaw_rate_noise': 0.05, 'latency': 0.05, 'dropout': 0.05},
}
#: A controller that takes its measurements as they come (no estimator, margins, hysteresis).
TRUSTING = [f'controller.{k}=0' for k in SENSOR_MODEL_KEYS]
W_MAX = 0.1          # [rad/s]
PATH_MAX = 0.02      # [m]
SIGN_MAX = 0.05
CONVERGE_S = 5.0     # [s]


def measure(case: str, seed: int, overrides: list[str]) -> dict[str, Any]:
    """One reference run's figures, all of the true states."""
    from coverage_sim.world.reference import simulate
    scenario = load_scenario(SCENARIOS / f'{case}.yaml', overrides, seed=seed)
    res = simulate(scenario, metrics_every=4)
    motion = motion_quality(res.t, res.states)
    out: dict[str, Any] = {
        'case': case, 'seed': seed, 'collisions': res.collisions,
        'boundary_exits': res.boundary_exits, 'mse_final': float(res.mse[-1]),
        'converged_time_s': converged_time(res.t, res.mse),
        'min_distance_over_2r': float(res.min_distance.min()) / (2.0 * scenario.radius),
        'mean_abs_w_last_half': float(motion.mean_abs_w.mean()),
        'v_sign_change_fraction_last_half': float(motion.sign_change_fraction.mean()),
        'path_last_5s_max_m': float(motion.path_last_5s_m.max()),
        'avoidance': scenario.agent(0).avoidance}
    if res.measured_errors is not None:
        out['measured'] = res.measured_errors
    if res.estimates is not None:
        from coverage_sim.world.metrics import estimation_errors
        out['estimated'] = estimation_errors(res.states[:-1], res.estimates)
    return out


def _measure(job: tuple[str, int, list[str]]) -> dict[str, Any]:
    return measure(*job)


def noise_free(overrides: list[str]) -> list[str]:
    """The overrides of a noisy run without what concerns sensing (the sensing block and the
    controller's model of its sensors).
    """
    sensor_model = tuple(f'controller.{k}=' for k in SENSOR_MODEL_KEYS)
    return [o for o in overrides if not o.startswith(('sensing.', *sensor_model))]


def study(cases: list[str], seeds: int, noisy: list[str], jobs: int = 1,
          cache: Path | None = None, shipped: bool = False) -> list[dict[str, Any]]:
    """Every (case, seed) without and with the sensing model: the noisy run's figures with
    the noise-free run's MSE beside them (``base_*``). The noise-free run takes the overrides
    of ``noisy`` that do not concern sensing (:func:`noise_free`), or none (``shipped``: the
    scenario as shipped). ``cache``: a JSON file keeping the noise-free runs (they do not
    depend on the sensing model).
    """
    known: dict[str, Any] = {}
    if cache is not None and cache.is_file():
        known = json.loads(cache.read_text())
    base = [] if shipped else noise_free(noisy)

    def key(case: str, seed: int) -> str:
        return '/'.join([case, str(seed), *base])

    base_jobs = [(c, s, base) for c in cases for s in range(1, seeds + 1)
                 if key(c, s) not in known]
    noisy_jobs = [(c, s, noisy) for c in cases for s in range(1, seeds + 1)]
    with Pool(max(1, jobs)) as pool:
        for row in pool.imap(_measure, base_jobs):
            known[key(row['case'], row['seed'])] = row
            if cache is not None:
                cache.write_text(json.dumps(known, indent=1) + '\n')
        rows = list(pool.imap(_measure, noisy_jobs))
    for row in rows:
        base_row = known[key(row['case'], row['seed'])]
        row['base_mse_final'] = base_row['mse_final']
        row['mse_ratio'] = row['mse_final'] / base_row['mse_final']
        row['base_collisions'] = base_row['collisions']
    return rows


def _settled(row: dict[str, Any]) -> bool:
    """Whether a row meets all three motion targets."""
    return bool(row['mean_abs_w_last_half'] <= W_MAX and row['path_last_5s_max_m'] <= PATH_MAX
                and row['v_sign_change_fraction_last_half'] <= SIGN_MAX)


def _mean(values: list[float]) -> str:
    """The mean of ``values`` for the table, '-' when there are none (exact measurements)."""
    return f'{np.mean(values):.3g}' if values else '-'


def table(rows: list[dict[str, Any]], mse_ratio: float = 1.5) -> str:
    """The markdown table of :func:`study`'s rows, one line per case."""
    lines = [f'| case | seeds | contacts (worst; seeds with 0) | exits | worst mean abs w, '
             f'last half [rad/s] | worst share of ticks v changes sign | worst path in the '
             f'last 5 s [m] | seeds settled | MSE / noise-free MSE (worst; seeds within '
             f'{mse_ratio:g}x) | converged < {CONVERGE_S:g} s | measured position RMS [m] | '
             f'estimate position RMS [m] |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for case in dict.fromkeys(r['case'] for r in rows):
        mine = [r for r in rows if r['case'] == case]
        n = len(mine)

        def worst(key: str, mine: list[dict[str, Any]] = mine) -> float:
            return max(float(r[key]) for r in mine)

        converged = [r['converged_time_s'] for r in mine]
        conv = (f'{sum(1 for c in converged if c is not None and c < CONVERGE_S)}/{n}'
                if mine[0]['avoidance'] == 'none' else '-')
        measured = [r['measured']['position_rms_m'] for r in mine if 'measured' in r]
        estimated = [r['estimated']['position_rms_m'] for r in mine if 'estimated' in r]
        lines.append(
            f'| {case} | {n} | {int(worst("collisions"))}; '
            f'{sum(1 for r in mine if r["collisions"] == 0)}/{n} | '
            f'{int(worst("boundary_exits"))} | {worst("mean_abs_w_last_half"):.3g} | '
            f'{worst("v_sign_change_fraction_last_half"):.1%} | '
            f'{worst("path_last_5s_max_m"):.3g} | {sum(1 for r in mine if _settled(r))}/{n} | '
            f'{worst("mse_ratio"):.3g}; '
            f'{sum(1 for r in mine if r["mse_ratio"] <= mse_ratio)}/{n} | {conv} | '
            f'{_mean(measured)} | {_mean(estimated)} |')
    return '\n'.join(lines) + '\n'


def main(argv: list[str] | None = None) -> int:
    """Entry point: parse, run, print the table (and write the rows as JSON)."""
    parser = argparse.ArgumentParser(prog='coverage noise-study', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--case', action='append', help=f'scenario name (default {CASES})')
    parser.add_argument('--seeds', type=int, default=5, help='seeds 1..K (default 5)')
    parser.add_argument('--noise', choices=sorted(NOISE), default='target',
                        help='sensing preset (default target; none: exact measurements, to see '
                             'what a --set alone changes); --set overrides its keys')
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='override a field of the noisy runs, e.g. sensing.dropout=0.1')
    parser.add_argument('--controller', choices=['coping', 'trusting'], default='coping',
                        help='coping (estimator, margins, hysteresis; default) or trusting '
                             '(measurements taken as they come)')
    parser.add_argument('--mse-ratio', type=float, default=1.5,
                        help='target of MSE / noise-free MSE (default 1.5)')
    parser.add_argument('--baseline', choices=['same', 'shipped'], default='same',
                        help='the noise-free run: same (the --set overrides that do not '
                             'concern sensing; default) or shipped (the scenario as shipped)')
    parser.add_argument('--jobs', type=int, default=1, help='processes (at most 2 here)')
    parser.add_argument('--out', help='directory for rows.json, table.md and the cache of '
                                      'the noise-free runs')
    args = parser.parse_args(argv)
    cases = args.case or list(CASES)
    noisy = [f'sensing.{k}={v}' for k, v in NOISE[args.noise].items()] + args.set + \
        (TRUSTING if args.controller == 'trusting' else [])
    try:
        for case in cases:
            load_scenario(SCENARIOS / f'{case}.yaml', noisy)
    except ScenarioError as exc:
        print(f'coverage noise-study: invalid scenario: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    rows = study(cases, args.seeds, noisy, args.jobs,
                 cache=out / 'noise_free.json' if out is not None else None,
                 shipped=args.baseline == 'shipped')
    text = table(rows, args.mse_ratio)
    versus = ' (against the scenarios as shipped)' if args.baseline == 'shipped' else ''
    print(f'{args.controller} controller, {" ".join(noisy) or "exact measurements"}, '
          f'seeds 1..{args.seeds}{versus}\n\n{text}')
    if out is not None:
        (out / 'rows.json').write_text(json.dumps(rows, indent=1) + '\n')
        (out / 'table.md').write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
