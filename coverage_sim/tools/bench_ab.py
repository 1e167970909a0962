"""Table 9 of ``coverage bench``: the cost of a scenario override, A/B with the two runs side
by side.

The speed of these machines drifts between runs seconds apart: the same pair of lockstep runs
of 20 robots, one after the other, gave ratios of CPU per tick from 0.92 to 1.37. Two runs
started together see the same machine, so the ratio of their costs cancels the drift. Each
pair is run A (the scenario as given, with ``coverage bench --set``) and run B (the same with
``--ab KEY=VALUE`` on top), on two ROS domains, with the same seed; the seed changes from pair
to pair and so does which run starts first. Each run has half the machine, so its ticks take
about twice the wall time of a run alone: work that is done per second (the runner's polling,
the visualizer's timer) weighs more per tick than in a run alone.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from coverage_sim import ROOT
from coverage_sim.tools.bench_report import write_table
from coverage_sim.tools.bench_system import OVERRIDES, ROLES, role_cpu

#: [s] wall clock a run of a pair may take beyond 60 s per simulated second before it is
#: ended (by its PID) and the table fails.
PAIR_TIMEOUT_MARGIN = 600.0


def run_command(case: str, n: int, k: int, duration: float, mode: str, seed: int,
                domain: int, out: Path, overrides: Sequence[str]) -> list[str]:
    """The ``coverage run`` of one side of a pair."""
    sets = [f'robots.count={n}', f'duration={duration}', 'simulator.startup_timeout=600',
            *(['simulator.barrier_timeout=30'] if mode == 'lockstep' else []), *overrides]
    return [sys.executable, '-m', 'coverage_sim.tools.cli', 'run',
            str(ROOT / 'config' / 'scenarios' / f'{case}.yaml'), '--out', str(out),
            '--seed', str(seed), '--mode', mode, '--robots-per-process', str(k),
            '--domain-id', str(domain), '--no-progress',
            *(x for s in sets for x in ('--set', s))]


def run_pair(case: str, n: int, k: int, duration: float, mode: str, seed: int,
             domains: tuple[int, int], tmp: Path, b_overrides: Sequence[str],
             b_first: bool) -> tuple[dict[str, Any], dict[str, Any]]:
    """Runs A and B started together (B first when ``b_first``); their summaries. A run that
    fails or outlasts its timeout raises RuntimeError (the other is ended by its PID).
    """
    sides = {'A': list(OVERRIDES), 'B': [*OVERRIDES, *b_overrides]}
    order = ['B', 'A'] if b_first else ['A', 'B']
    procs: dict[str, subprocess.Popen[bytes]] = {}
    outs = {side: tmp / f'{side}_s{seed}' for side in sides}
    timeout = PAIR_TIMEOUT_MARGIN + 60.0 * duration
    try:
        for side in order:
            domain = domains[0] if side == 'A' else domains[1]
            log = open(tmp / f'{side}_s{seed}.log', 'wb')
            procs[side] = subprocess.Popen(
                run_command(case, n, k, duration, mode, seed, domain, outs[side],
                            sides[side]), stdout=log, stderr=subprocess.STDOUT,
                env=os.environ.copy())
            log.close()
        for side in order:
            code = procs[side].wait(timeout=timeout)
            if code != 0:
                raise RuntimeError(f'run {side} of seed {seed} exited with code {code}; see '
                                   f'{tmp / f"{side}_s{seed}.log"}')
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    a, b = (json.loads((outs[side] / 'summary.json').read_text()) for side in ('A', 'B'))
    b['differs_in'] = scenario_difference(outs['A'] / 'scenario.yaml',
                                          outs['B'] / 'scenario.yaml')
    return a, b


def flat(value: Any, prefix: str = '') -> dict[str, Any]:
    """A scenario's fields by dotted key (lists as values)."""
    if not isinstance(value, dict):
        return {prefix: value}
    out: dict[str, Any] = {}
    for key, sub in value.items():
        out.update(flat(sub, f'{prefix}.{key}' if prefix else str(key)))
    return out


def scenario_difference(a: Path, b: Path) -> list[str]:
    """The dotted keys whose values differ between two runs' scenario.yaml: what the B runs
    changed, as the runs recorded it.
    """
    import yaml
    fa, fb = (flat(yaml.safe_load(p.read_text())) for p in (a, b))
    return sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))


def table_ab(out: Path, case: str, n: int, k: int, duration: float, mode: str, pairs: int,
             b_overrides: Sequence[str], domains: tuple[int, int]) -> str:
    """Table 9: per role (and all roles), the CPU per tick of A and of B (medians over the
    pairs) and the ratio B / A of each pair (median, min, max). Without ``b_overrides`` it
    is an A/A: the spread of its ratios is the noise floor of this machine. ``domains``: the
    ROS_DOMAIN_IDs of the A runs and of the B runs.
    """
    columns = [*ROLES, 'all']
    ratios: dict[str, list[float]] = {c: [] for c in columns}
    cost: dict[str, dict[str, list[float]]] = {'A': {c: [] for c in columns},
                                               'B': {c: [] for c in columns}}
    rtf: dict[str, list[float]] = {'A': [], 'B': []}
    differs: set[str] = set()
    with tempfile.TemporaryDirectory() as tmp:
        for pair in range(pairs):
            a, b = run_pair(case, n, k, duration, mode, pair + 1, domains, Path(tmp),
                            b_overrides, b_first=pair % 2 == 1)
            differs.update(b['differs_in'])
            for side, summary in (('A', a), ('B', b)):
                per_role = role_cpu(summary)
                values = [*per_role, sum(v for v in per_role if math.isfinite(v))]
                for c, v in zip(columns, values):
                    cost[side][c].append(v)
                rtf[side].append(float(summary['real_time_factor']))
            for c in columns:
                # A role whose CPU in steady state stayed below the clock's resolution (10 ms:
                # the runner of a short run) in A or B has no ratio.
                a_ms, b_ms = cost['A'][c][-1], cost['B'][c][-1]
                ratios[c].append(b_ms / a_ms if a_ms > 0.0 and b_ms > 0.0 else math.nan)
    rows = []
    for c in columns:
        r = [x for x in ratios[c] if math.isfinite(x)]
        rows.append([c, round(statistics.median(cost['A'][c]), 3),
                     round(statistics.median(cost['B'][c]), 3),
                     *(round(v, 3) for v in ((statistics.median(r), min(r), max(r))
                                             if r else (math.nan,) * 3))])
    what = ' '.join(b_overrides) if b_overrides else 'nothing (A/A)'
    common = f' (both: --set {" ".join(OVERRIDES)})' if OVERRIDES else ''
    return write_table(
        out, 'ab', ['role', 'A_cpu_ms_per_tick', 'B_cpu_ms_per_tick', 'ratio_median',
                    'ratio_min', 'ratio_max'], rows,
        f'9. A/B side by side: {case}, N = {n}, K = {k}, {mode}, {duration:g} s, {pairs} '
        f'pair(s); B sets {what}{common}',
        f'CPU per tick in steady state [ms], medians over the pairs; ratio B / A of each pair '
        f'(run together, same seed). Real-time factor of A '
        f'{statistics.median(rtf["A"]):.2f}, of B {statistics.median(rtf["B"]):.2f} (each '
        f'run had half the machine). All ratios of all roles: '
        f'{", ".join(f"{x:.3f}" for x in ratios["all"])}. The scenarios B ran differ from '
        f'A\'s in: {", ".join(sorted(differs)) or "nothing"}.')
