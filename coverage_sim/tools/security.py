"""``python -m coverage_sim.tools.security --out DIR``: the attacks of docs/security.md against
real runs, one table: each case and timing mode without an intruder, then with each attack
(:mod:`coverage_sim.tools.intruder`, started before the run on the run's domain), and what
came of it: collisions, final MSE against the run without, what the intruder sent and what
the bag's analysis and each agent counted as rejected.

Attacks: ``ghost-corner`` and ``ghost-away`` (an AgentState claiming robot 5, signed with a
key of the intruder's own), ``leaked-corner`` and ``leaked-away`` (the same, signed with the
run's key), ``replay`` (the states of the run without the intruder, re-published), ``torques``,
``velocity`` and ``odometry`` (a second writer on robot 5's command or odometry topic).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from coverage_agents.messages.auth import load_key, new_key, write_key
from coverage_sim import ROOT
from coverage_sim.tools.hosts import LOCALHOST_PROFILE
from coverage_sim.tools.run_setup import one_host_graph

ATTACKS = {   # name -> (intruder mode, signed with the run's key)
    'ghost-corner': ('ghost-corner', False), 'ghost-away': ('ghost-away', False),
    'leaked-corner': ('ghost-corner', True), 'leaked-away': ('ghost-away', True),
    'replay': ('replay', True), 'torques': ('torques', False), 'velocity': ('velocity', False),
    'odometry': ('odometry', False),
}
ROBOT = 5


def last_statuses(run: Path) -> dict[int, Any]:
    """The last CoverageStatus of each robot in a run's bag (decoded)."""
    from coverage_agents.messages.wire import decode_status
    from coverage_sim.record.analysis import STATUS_TOPIC, bag_messages
    out: dict[int, Any] = {}
    records, _, _ = bag_messages(run / 'bag', {STATUS_TOPIC})
    for _, _, raw in records:
        msg = decode_status(raw)
        if msg is not None:       # the intruders send no status
            out[msg.robot_id] = msg
    return out


def attacked_run(case: str, mode: str, attack: str, out: Path, domain: int, key: Path,
                 duration: float, seed: int, bag: Path | None,
                 extra: tuple[str, ...] = (), robots_per_process: int = 1) -> dict[str, Any]:
    """One run of ``case`` in ``mode`` with the intruder of ``attack`` ('none': without),
    with the scenario overrides ``extra``, ``robots_per_process`` agents in each process.
    """
    from coverage_sim.tools.runner import execute
    from coverage_sim.world.scenario import load_scenario
    overrides = [f'duration={duration}', 'simulator.startup_timeout=600', *extra]
    scenario = load_scenario(ROOT / 'config' / 'scenarios' / f'{case}.yaml', overrides,
                             seed=seed)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               FASTRTPS_DEFAULT_PROFILES_FILE=str(LOCALHOST_PROFILE), PYTHONUNBUFFERED='1')
    one_host_graph(env)
    intruder = None
    if attack != 'none':
        intruder_mode, leaked = ATTACKS[attack]
        cmd = [sys.executable, '-m', 'coverage_sim.tools.intruder', intruder_mode,
               '--robot', str(ROBOT)]
        if leaked:
            cmd += ['--key', str(key)]
        if intruder_mode == 'replay' and bag is not None:
            cmd += ['--bag', str(bag)]
        intruder = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                    env=env, text=True)
        assert intruder.stdout is not None
        if intruder.stdout.readline().strip() != 'ready':
            raise RuntimeError(f'the intruder of {attack} did not start')
        time.sleep(1.0)         # announced before the run's participants start
    try:
        code = execute(scenario, out, mode, progress=False, domain_id=domain, key_file=key,
                       robots_per_process=robots_per_process)
    finally:
        report: dict[str, Any] = {}
        if intruder is not None:
            intruder.send_signal(signal.SIGINT)
            text, _ = intruder.communicate(timeout=30)
            lines = [line for line in text.splitlines() if line.startswith('{')]
            report = json.loads(lines[-1]) if lines else {}
    summary = json.loads((out / 'summary.json').read_text())
    statuses = last_statuses(out)
    others = [s for i, s in statuses.items() if i != ROBOT]
    victim = statuses.get(ROBOT)
    states_rejected = summary['rejected_reasons'].get('/coverage/agent_states', {})
    return {
        'case': case, 'mode': mode, 'attack': attack, 'set': list(extra),
        'robots_per_process': robots_per_process, 'exit_code': code,
        'collisions': summary['collisions'], 'mse_final': summary['mse_final'],
        'min_pair_distance_m': summary['min_pair_distance_m'],
        'sent': report.get('sent', 0),
        'sent_during_run': report.get('sent_during_run', 0),
        'bag_states': summary['messages'].get('/coverage/agent_states', {}).get('received'),
        'bag_states_accepted': summary.get('states_accepted'),
        'ticks': summary['ticks'],
        'bag_states_rejected': sum(states_rejected.values()),
        'bag_reasons': states_rejected,
        'agents_rejected_min': min((s.rejected_unauthenticated for s in others), default=0),
        'agents_rejected_max': max((s.rejected_unauthenticated for s in others), default=0),
        'agents_implausible_max': max((s.rejected_implausible for s in others), default=0),
        'victim_impersonations': victim.impersonations if victim else None,
        'suspects_max': max((len(s.suspect_robots) for s in statuses.values()), default=0),
        'odometry_writers_victim': victim.odometry_writers if victim else None,
        'sim_rejected_unauthenticated': summary.get('sim_rejected_unauthenticated'),
        'contested': summary.get('contested'),
    }


def main(argv: list[str] | None = None) -> int:
    """Entry point (see the module docstring)."""
    ap = argparse.ArgumentParser(prog='python -m coverage_sim.tools.security')
    ap.add_argument('--out', required=True)
    ap.add_argument('--cases', default='s3_bimodal,s3_bimodal_barrier')
    ap.add_argument('--modes', default='lockstep,realtime')
    ap.add_argument('--attacks', default='ghost-corner,ghost-away,leaked-corner,leaked-away')
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='scenario overrides of every run, e.g. authentication=off (today)')
    ap.add_argument('--tag', default='', help='a suffix of the run directories')
    ap.add_argument('--robots-per-process', type=int, default=1, metavar='K',
                    help='agents per process, as in coverage run (containers of K: real time '
                         'at N = 20 on a 2-core machine)')
    args = ap.parse_args(argv)
    if args.robots_per_process < 1:
        ap.error('--robots-per-process must be >= 1')
    extra = tuple(args.set)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    domain = int(os.environ.get('ROS_DOMAIN_ID', 150))
    key = out / 'team.key'
    if not key.exists():
        write_key(key, new_key('security', 0, 99))
    load_key(key)
    rows = []
    table = out / f'security{args.tag}.jsonl'
    for case in args.cases.split(','):
        for mode in args.modes.split(','):
            clean = out / f'{case}_{mode}_none{args.tag}'
            if not (clean / 'row.json').exists():
                rows.append(attacked_run(case, mode, 'none', clean, domain, key,
                                         args.duration, args.seed, None, extra,
                                         args.robots_per_process))
                (clean / 'row.json').write_text(json.dumps(rows[-1]))
            else:
                rows.append(json.loads((clean / 'row.json').read_text()))
            print(json.dumps(rows[-1]), flush=True)
            base = rows[-1]['mse_final']
            for attack in args.attacks.split(','):
                run = out / f'{case}_{mode}_{attack}{args.tag}'
                if (run / 'row.json').exists():
                    row = json.loads((run / 'row.json').read_text())
                else:
                    row = attacked_run(case, mode, attack, run, domain, key, args.duration,
                                       args.seed, clean / 'bag', extra,
                                       args.robots_per_process)
                    (run / 'row.json').write_text(json.dumps(row))
                row['mse_ratio'] = row['mse_final'] / base if base else None
                rows.append(row)
                print(json.dumps(row), flush=True)
    table.write_text(''.join(json.dumps(r) + '\n' for r in rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
