"""Tables 4, 5 and 7 of ``coverage bench``: the transport ceiling of this machine, the ROS
system end to end in lockstep and on the wall clock, and the per-tick cost model that ties
them (receptions per tick times the CPU per reception of table 4).
"""

from __future__ import annotations

import json
import math
import os
import selectors
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coverage_sim import ROOT
from coverage_sim.tools.bench_report import write_table
from coverage_sim.tools.run_setup import one_host_graph

# -- 4: transport ceiling --------------------------------------------------------------------
TRANSPORT_PEER = r"""
import faulthandler, resource, sys, time, rclpy
from rclpy.clock import Clock, ClockType
from rclpy.task import Future
from coverage_msgs.msg import AgentState
from coverage_agents.nodes.ros_common import STATES_QOS
from coverage_agents.messages.wire import decode_agent_state, encode_agent_state
rate, seconds, executor_kind, start_at = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3], \
    float(sys.argv[4])
EXIT_GRACE_S = float(sys.argv[5])
rclpy.init()
node = rclpy.create_node('peer')
count = [0]
# as the agents receive states: raw bytes, decoded by coverage_agents.messages.wire
def on_state(data):
    decode_agent_state(data)
    count[0] += 1
pub = node.create_publisher(AgentState, '/bench/states', STATES_QOS)
node.create_subscription(AgentState, '/bench/states', on_state, STATES_QOS, raw=True)
msg = encode_agent_state(0.0, 'world', 1, 'robot_1', 0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.1)
if executor_kind == 'events':
    from rclpy.experimental import EventsExecutor
    ex = EventsExecutor()
else:
    ex = rclpy.executors.SingleThreadedExecutor()
ex.add_node(node)
while time.time() < start_at:
    ex.spin_once(timeout_sec=0.05)
c0 = count[0]
u0 = resource.getrusage(resource.RUSAGE_SELF)
done = Future()
steady = Clock(clock_type=ClockType.STEADY_TIME)
node.create_timer(1.0 / rate, lambda: pub.publish(msg), clock=steady)
node.create_timer(seconds, lambda: done.done() or done.set_result(True), clock=steady)
give_up = time.monotonic() + seconds + 30.0
while not done.done() and time.monotonic() < give_up:   # as run_node spins
    ex.spin_until_future_complete(done, timeout_sec=0.5)
u1 = resource.getrusage(resource.RUSAGE_SELF)
print(count[0] - c0, (u1.ru_utime + u1.ru_stime) - (u0.ru_utime + u0.ru_stime), flush=True)
# as run_node ends: a shutdown that outlasts its grace writes every thread's stack to stderr
# and exits (faulthandler's watchdog is a C thread), so a hang names where it hangs
faulthandler.dump_traceback_later(EXIT_GRACE_S, exit=True)
ex.shutdown()
node.destroy_node()
rclpy.try_shutdown()
faulthandler.cancel_dump_traceback_later()
"""


#: Seconds a peer has to end after it printed its count; then its faulthandler writes its
#: threads' stacks to stderr and exits (code 1), and the bench counts it as a slow exit.
PEER_EXIT_GRACE_S = 5.0


class TransportError(RuntimeError):
    """A transport peer that gave no count: names its PID (and its exit code if it ended)."""


def _read_counts(procs: Sequence[subprocess.Popen[str]], deadline: float) -> list[str]:
    """Each peer's line of output (its count and CPU), read as it comes (a peer is not
    waited for to end before the others are read); raises TransportError for a peer that gave
    none by ``deadline`` (time.monotonic) or ended without one.
    """
    lines: dict[int, str] = {}
    with selectors.DefaultSelector() as sel:
        for k, p in enumerate(procs):
            assert p.stdout is not None
            sel.register(p.stdout, selectors.EVENT_READ, k)
        while len(lines) < len(procs):
            left = deadline - time.monotonic()
            ready = sel.select(timeout=max(0.0, left)) if left > 0 else []
            if not ready:
                k = next(k for k in range(len(procs)) if k not in lines)
                raise TransportError(f'transport peer PID {procs[k].pid} printed no count '
                                     f'within the deadline')
            for key, _ in ready:
                k = key.data
                line = key.fileobj.readline()     # type: ignore[union-attr]
                sel.unregister(key.fileobj)
                if not line.strip():
                    raise TransportError(f'transport peer PID {procs[k].pid} ended without a '
                                         f'count (exit code {procs[k].wait()})')
                lines[k] = line
    return [lines[k] for k in range(len(procs))]


def transport(n: int, rate: float, seconds: float, executor: str,
              domain: int) -> tuple[float, float, int]:
    """(receptions per second, CPU microseconds per reception, slow exits) of a bare rclpy
    swarm, in the graph of a run (:func:`one_host_graph`: UDP on 127.0.0.1). A slow exit is a
    peer that did not end within PEER_EXIT_GRACE_S of giving its count (its stacks are in
    the bench's stderr); its count still counts.
    """
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    one_host_graph(env, n)
    start_at = time.time() + 4.0 + 0.15 * n   # everyone discovered before measuring
    procs = [subprocess.Popen([sys.executable, '-c', TRANSPORT_PEER, str(rate), str(seconds),
                               executor, str(start_at), str(PEER_EXIT_GRACE_S)], env=env,
                              stdout=subprocess.PIPE, text=True) for _ in range(n)]
    total = cpu = 0.0
    slow = 0
    try:
        for line in _read_counts(procs, time.monotonic() + 120 + seconds):
            got, used = line.split()
            total += float(got)
            cpu += float(used)
        end_by = time.monotonic() + PEER_EXIT_GRACE_S + 5.0
        for p in procs:
            try:
                code = p.wait(timeout=max(0.1, end_by - time.monotonic()))
            except subprocess.TimeoutExpired:
                code = None
            slow += code != 0
    finally:
        for p in procs:            # a peer that hung: ended by its PID, never by name
            if p.poll() is None:
                p.kill()
                p.wait()
            if p.stdout:
                p.stdout.close()
    return total / seconds, 1e6 * cpu / max(total, 1.0), slow


def table_transport(out: Path, n: int, rates: Sequence[float], seconds: float,
                    domain: int) -> tuple[str, float, float]:
    """Receptions/s of N processes at several rates, for both executors; the ceiling (the
    most receptions per second of the EventsExecutor, which the nodes spin) and its CPU per
    reception [us].
    """
    rows = []
    ceiling = cost = 0.0
    for executor in ('events', 'single_threaded'):
        for f in rates:
            rec, cpu, slow = transport(n, f, seconds, executor, domain)
            rows.append([executor, n, f, n * n * f, rec, cpu, slow])
            if executor == 'events' and rec > ceiling:
                ceiling, cost = rec, cpu
    text = write_table(out, 'transport', ['executor', 'N', 'rate_hz', 'offered_per_s',
                                          'receptions_per_s', 'cpu_us_per_reception',
                                          'slow_exits'], rows,
                       f'4. Transport ceiling: {n} rclpy processes, one shared topic, '
                       f'AgentState received raw and decoded as the agents do, spun as '
                       f'run_node spins',
                       f'Ceiling (EventsExecutor, max over rates): {ceiling:.0f} receptions/s, '
                       f'{cost:.0f} us of CPU per reception (its publication included). The '
                       f'shares of tables 5 and 7 are of this ceiling. slow_exits: peers '
                       f'that had not ended {PEER_EXIT_GRACE_S:g} s after giving their count '
                       f'(their stacks went to stderr; their counts count).')
    return text, ceiling, cost


# -- 5: the system ---------------------------------------------------------------------------
#: Scenario overrides of every system run (``coverage bench --set KEY=VALUE``, e.g.
#: authentication=off for an A/B of its cost).
OVERRIDES: list[str] = []


def system_run(n: int, k: int, duration: float, domain: int, tmp: Path,
               case: str = 's1_gaussian', mode: str = 'lockstep', seed: int = 1
               ) -> dict[str, Any]:
    """One run of ``case`` with N robots, K per process; its summary."""
    from coverage_sim.tools.runner import execute
    from coverage_sim.world.scenario import load_scenario
    overrides = [f'robots.count={n}', f'duration={duration}', 'simulator.startup_timeout=600',
                 *OVERRIDES]
    if mode == 'lockstep':    # a slow machine must not drop robots from the barrier
        overrides.append('simulator.barrier_timeout=30')
    scenario = load_scenario(ROOT / 'config' / 'scenarios' /
                             f'{case}.yaml', overrides, seed=seed)
    out = tmp / f'{case}_{mode}_n{n}_k{k}_s{seed}'
    code = execute(scenario, out, mode, progress=False, domain_id=domain,
                   robots_per_process=k)
    summary = json.loads((out / 'summary.json').read_text())
    summary['exit_code'] = code
    return summary


#: Who reads each topic of a run, besides the recorder (which reads every one): states,
#: every agent process and the visualizer; statuses, the runner and the visualizer; a
#: robot's odometry, its agent; its commands, the simulator; /clock, every agent process
#: and the visualizer (use_sim_time); sim status, the runner.
READERS = {'/coverage/agent_states': ('agent_processes', 'visualizer'),
           '/coverage/status': ('runner', 'visualizer'), '/odom': ('agent',),
           '/wheel_torques': ('simulator',), '/cmd_vel': ('simulator',),
           '/clock': ('agent_processes', 'visualizer'), '/coverage/sim_status': ('runner',)}


def run_receptions(summary: dict[str, Any]) -> float:
    """The DDS receptions of a whole run: each sample the recorder received (one reception
    each, in summary.json's ``messages``) times the number of nodes that read its topic
    (:data:`READERS`).
    """
    n = int(summary['n_robots'])
    k = int(summary.get('robots_per_process') or 1)
    count = {'agent_processes': math.ceil(n / k), 'visualizer': 1, 'runner': 1, 'agent': 1,
             'simulator': 1}
    total = 0.0
    for topic, c in summary['messages'].items():
        key = next((t for t in READERS if topic.endswith(t)), None)
        readers = 1 + (sum(count[r] for r in READERS[key]) if key else 0)
        total += readers * float(c['received'])
    return total


#: The roles whose CPU per tick the system tables give.
ROLES = ('agent', 'simulator', 'recorder', 'visualizer', 'runner')


def role_cpu(summary: dict[str, Any]) -> list[float]:
    """CPU per tick [ms] of each role of :data:`ROLES` in steady state (NaN for a role with
    no process alive at the end of the run).
    """
    steady = max(1, int(summary['steady_ticks']))
    p = summary['processes']
    return [1e3 * p.get(role, {}).get('cpu_s_steady', math.nan) / steady for role in ROLES]


def table_system(out: Path, sizes: Sequence[int], container_ks: Sequence[int],
                 duration: float, domain: int, ceiling: float, single_max: int = 50
                 ) -> tuple[str, list[list[Any]]]:
    """Real-time factor and costs of the ROS system, per N and mode (one process per robot
    up to ``single_max`` robots, and K per process for each K in ``container_ks``).
    The column ``at_rtf1_of_ceiling`` is the share of this machine's transport ceiling
    (table 4) that the run's receptions take at a real-time factor of 1: above 1, real time
    is out of reach whatever the nodes compute.
    """
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            for k in (1, *container_ks):
                if k > n or (k == 1 and n > single_max):
                    continue
                s = system_run(n, k, duration, domain, Path(tmp))
                ticks = s['ticks'] - 1
                wall = s['simulation_wall_time_s']
                per_tick = run_receptions(s) / max(1, ticks)
                rec_s = per_tick * ticks / wall
                at_rtf1 = per_tick * ticks / s['sim_time_s'] if s['sim_time_s'] else math.nan
                cpu = role_cpu(s)
                agent = s['processes'].get('agent', {'peak_mb_max': math.nan,
                                                     'peak_mb_mean': math.nan, 'count': 0})
                rows.append([n, 'one per robot' if k == 1 else f'container K={k}',
                             s['real_time_factor'], 1e3 * wall / ticks, per_tick, rec_s,
                             rec_s / ceiling if ceiling else math.nan,
                             at_rtf1 / ceiling if ceiling else math.nan,
                             sum(cpu), *cpu,   # NaN for a role with no process at the end
                             agent['peak_mb_max'], agent['peak_mb_mean'] * agent['count'] / n,
                             len(s.get('killed_at_stop', []))])
    if rows:
        figure_rtf(rows, out / 'rtf_vs_n.png')
    text = write_table(out, 'system', ['N', 'mode', 'real_time_factor', 'wall_ms_per_tick',
                                       'receptions_per_tick', 'receptions_per_s',
                                       'of_ceiling',
                                       'at_rtf1_of_ceiling', 'all_cpu_ms_tick',
                                       'agents_cpu_ms_tick',
                                       'simulator_cpu_ms_tick', 'recorder_cpu_ms_tick',
                                       'visualizer_cpu_ms_tick', 'runner_cpu_ms_tick',
                                       'peak_mb_per_process', 'mb_per_robot',
                                       'killed_at_stop'], rows,
                       f'5. ROS system, lockstep, s1_gaussian, {duration} s sim (CPU per tick '
                       f'in steady state: after the first simulated second)',
                       '![real-time factor vs N](rtf_vs_n.png)' if rows else '')
    return text, rows


def table_realtime(out: Path, sizes: Sequence[tuple[int, int]], duration: float,
                   seeds: int, domain: int, ceiling: float, case: str = 's3_bimodal') -> str:
    """``case`` on the wall clock: timing, lateness and safety, per N, K and seed; a size that
    fails is named under the table (RuntimeError when every one fails).
    """
    from coverage_sim.record.analysis import START_UP_S, read_bag
    rows = []
    failed = []
    with tempfile.TemporaryDirectory() as tmp:
        for n, k in sizes:
            for seed in range(1, seeds + 1):
                try:
                    s = system_run(n, k, duration, domain, Path(tmp), case=case,
                                   mode='realtime', seed=seed)
                    data = read_bag(Path(tmp) / f'{case}_realtime_n{n}_k{k}_s{seed}')
                except Exception as exc:  # noqa: BLE001 - one size failing ends only its row
                    failed.append(f'N={n} K={k} seed {seed}: {type(exc).__name__}: {exc}')
                    continue
                late = data.sim_status.get('lateness', {})
                expected = max(1, int(late.get('expected', 0)))
                later = s.get('within_one_period_from_start_up')   # the run's summary
                rec_s = run_receptions(s) / max(s['simulation_wall_time_s'], 1e-9)
                rows.append([n, 'one per robot' if k == 1 else f'container K={k}', seed,
                             s['real_time_factor'], 1e3 * late.get('p50_s', math.nan),
                             1e3 * late.get('p99_s', math.nan), 1e3 * late.get('max_s', math.nan),
                             late.get('within_period', 0) / expected,
                             math.nan if later is None else later,
                             data.sim_status.get('command_timeouts'),
                             data.sim_status.get('ticks_behind'), s['collisions'],
                             s['boundary_exits'], s['mse_final'],
                             float(np.abs(data.states[:, :, 4]).max()), rec_s,
                             rec_s / ceiling if ceiling else math.nan, sum(role_cpu(s)),
                             len(s.get('killed_at_stop', []))])
    if failed and not rows:
        raise RuntimeError('; '.join(failed))
    return write_table(out, 'realtime', ['N', 'mode', 'seed', 'real_time_factor',
                                         'lateness_p50_ms', 'lateness_p99_ms',
                                         'lateness_max_ms', 'within_one_period',
                                         f'within_from_{START_UP_S:g}s', 'command_timeouts',
                                         'ticks_behind', 'collisions',
                                         'boundary_exits', 'mse_final', 'max_abs_w',
                                         'receptions_per_s', 'of_ceiling', 'all_cpu_ms_tick',
                                         'killed_at_stop'], rows,
                       f'7. Real time, {case}, {duration} s on the wall clock (lateness: '
                       f'from the odometry to its command at the simulator, wall ms; '
                       f'within_from_{START_UP_S:g}s: the share within one period of the '
                       f'commands from t = {START_UP_S:g} s on, when the start, every robot '
                       f'moving at once, is over)',
                       ''.join(f'Not measured: {f}\n' for f in failed))


def table_cost_model(out: Path, system_rows: list[list[Any]], cost_us: float) -> str:
    """Table 8: the per-tick cost model against table 5: CPU per tick predicted as the
    run's receptions per tick times table 4's CPU per reception, and measured.
    """
    rows = [[r[0], r[1], r[4], cost_us, 1e-3 * r[4] * cost_us, r[8],
             r[8] / (1e-3 * r[4] * cost_us) if cost_us and r[4] else math.nan]
            for r in system_rows]
    return write_table(
        out, 'cost_model', ['N', 'mode', 'receptions_per_tick', 'cpu_us_per_reception',
                            'predicted_cpu_ms_tick', 'measured_cpu_ms_tick',
                            'measured_over_predicted'], rows,
        '8. Cost model: CPU per tick of all roles = receptions per tick x CPU per reception '
        '(table 4)',
        'Receptions per lockstep tick, N robots, K per process: ceil(N/K) N states (each agent '
        'process receives every state once) + N odometry + N commands + ceil(N/K) /clock, and '
        'the recorder (every sample), the visualizer (states, statuses, /clock) and the runner '
        '(statuses, sim status). To predict your machine, run table 4 there (`coverage bench '
        '--out DIR --only 4`) and multiply.')


def figure_rtf(rows: list[list[Any]], path: Path) -> None:
    """Real-time factor vs N for both modes."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    for mode in sorted({r[1] for r in rows}):
        pts = [(r[0], r[2]) for r in rows if r[1] == mode]
        ax.plot(*zip(*pts, strict=True), 'o-', label=mode)
    ax.axhline(1.0, color='grey', ls='--', lw=0.8)
    ax.set_xlabel('robots N')
    ax.set_ylabel('real-time factor (lockstep)')
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=200)
    plt.close(fig)
