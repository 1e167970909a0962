"""``coverage run``: start the simulator, the recorder and one agent process per robot.

The run directory gets scenario.yaml (resolved), params/ (the ROS parameter files the
processes were started with), logs/ (one file per process), bag/, summary.json and, unless
the run was given one (--key), the run's team key team.key (mode 0600; the parameter files
name it, the bag never holds it). Each run uses its own ROS_DOMAIN_ID (unless the caller set
one) and localhost discovery.

A run is a :class:`Session` in phases: it is set up (nothing starts before the configuration
is known to be good), starts its processes, supervises them (faults, exits) until the
simulator ends, measures them, waits for every robot's answer to the last tick, stops them and
writes its summary from the bag.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coverage_agents.messages.auth import load_key
from coverage_agents.nodes.ros_common import DUMP_SIGNAL
from coverage_sim.tools.hosts import Placement, check_groups, describe, enter_netns
from coverage_sim.tools.processes import Child, Run, process_usage
from coverage_sim.tools.progress import ProgressWatcher
from coverage_sim.tools.run_setup import (
    LIVE_MODULE,
    REALTIME_STATUS_PERIOD,
    agent_command,
    agent_groups,
    node_commands,
    prepare,
    run_environment,
)
from coverage_sim.tools.shm import clean_zombie_ports
from coverage_sim.world.scenario import Scenario

#: Wall seconds the recorder gets to close its bag after SIGINT before it is killed: closing
#: writes the MCAP index and metadata.yaml, a second or two even on a loaded machine.
RECORDER_CLOSE_TIMEOUT = 120.0
#: Sim seconds after which a run counts as started up (CPU per tick is measured after it).
WARMUP_S = 1.0
#: Wall seconds to wait after the last tick for every live agent's answer to it.
FINAL_ANSWER_TIMEOUT = 10.0
#: Share over v_max of a robot's true speed beyond which a run warns (speed_report).
SPEED_SLACK = 0.25
#: [s] Real time: an agent has answered the end when its newest status is at most this much
#: older than the last tick. A robot does not step on a measurement its sensor lost, so with
#: sensing dropouts the last tick often goes unanswered; waiting for it held every such run
#: FINAL_ANSWER_TIMEOUT longer and named robots that had not fallen silent.
FINAL_ANSWER_SLACK_S = 0.25
#: A real-time run whose share of commands within one period (from START_UP_S on) is below
#: this says that the machine did not keep up.
KEPT_UP = 0.95


def _stopper(session: Session) -> Callable[[int, object], None]:
    """The runner's handler of SIGINT and SIGTERM: stop the run (children stopped cleanly) by
    KeyboardInterrupt, raised at once or, while the watcher spins its executor, once the spin
    has returned (ProgressWatcher.spin).
    """
    def stop(signum: int, frame: object) -> None:
        if session.watcher is None or not session.watcher.interrupt():
            raise KeyboardInterrupt
    return stop


#: Wall seconds the runner waits for a process it sent SIGKILL to be gone.
KILL_REAP_TIMEOUT = 5.0
FAULT_SIGNALS = {'kill': signal.SIGKILL, 'term': signal.SIGTERM, 'stop': signal.SIGSTOP,
                 'cont': signal.SIGCONT}


@dataclass(frozen=True)
class Fault:
    """A fault to inject: ``kill`` (SIGKILL), ``term`` (SIGTERM), ``stop`` (SIGSTOP: the
    process freezes, as a starved computer does), ``cont`` (SIGCONT) or ``restart`` a process
    (``robot_<i>``, ``simulator`` or ``recorder``; restart: agents only) at sim time ``t``.
    """

    action: str
    target: str
    t: float

    @staticmethod
    def parse(text: str, n: int) -> Fault:
        """Parse ``ACTION:TARGET@T``, e.g. ``kill:robot_2@3.0``; ValueError names the part."""
        try:
            action, rest = text.split(':', 1)
            target, when = rest.split('@', 1)
            t = float(when)
        except ValueError:
            raise ValueError(f'--fault {text!r} must look like kill:robot_2@3.0') from None
        if action not in FAULT_SIGNALS and action != 'restart':
            raise ValueError(f'--fault {text!r}: action must be kill, term, stop, cont or '
                             f'restart')
        agents = {f'robot_{i}' for i in range(n)}
        if target not in agents | {'simulator', 'recorder'}:
            raise ValueError(f'--fault {text!r}: target must be robot_0..robot_{n - 1}, '
                             f'simulator or recorder')
        if action == 'restart' and target not in agents:
            raise ValueError(f'--fault {text!r}: only agents can be restarted')
        if not t >= 0:
            raise ValueError(f'--fault {text!r}: the time must be >= 0')
        return Fault(action, target, t)


class Session:
    """One ``coverage run`` in progress (see :func:`execute` for the arguments)."""

    def __init__(self, scenario: Scenario, out: Path, mode: str, progress: bool = True,
                 domain_id: int | None = None, faults: list[Fault] | None = None,
                 robots_per_process: int = 1, markers: bool = True,
                 live: tuple[str, int] | None = None,
                 placement: Placement | None = None,
                 key_file: str | Path | None = None, fork_server: bool = True) -> None:
        """Set the run up: its environment (ValueError before anything is written), its
        directory and parameter files, and the commands of its processes.
        """
        self.scenario, self.out, self.mode, self.progress = scenario, out, mode, progress
        self.robots_per_process, self.live, self.placement = robots_per_process, live, placement
        self.fork_server = fork_server and placement is None   # --hosts: python -m on hosts
        agent_processes = -(-scenario.n_robots // robots_per_process)
        # simulator, recorder, the runner's own node, the visualizer and the live view
        participants = agent_processes + 3 + int(markers) + int(live is not None)
        # multicast discovery (--hosts) has no limit
        self.env = run_environment(domain_id, 0 if placement else participants, mode)
        # Ports left by processes of this domain that died abruptly, whose mutex may be held
        # for ever: a process of this run that met one would hang (tools/shm.py).
        clean_zombie_ports(int(self.env['ROS_DOMAIN_ID']))
        if placement is not None:
            check_groups(placement, agent_groups(scenario.n_robots, robots_per_process))
        self.paths = prepare(scenario, out, mode, agent_processes, key_file=key_file)
        self.key = load_key(self.paths['key']) if 'key' in self.paths else None
        self.run = Run(scenario, out, self.env, placement=placement)
        self.pending = sorted(faults or [], key=lambda f: f.t)
        self.commands = node_commands(scenario, out, self.paths, robots_per_process, markers)
        self.groups = [c.robots for c in self.commands if c.role == 'agent']
        self.wall0 = time.monotonic()
        self.dropped: list[int] = []
        self.restarted: list[int] = []
        self.watcher: ProgressWatcher | None = None
        self.usage: dict[str, dict[str, Any]] = {}
        # Steady state: CPU of every process when the sim passes warm_t (start-up is over),
        # so that summary.json can give CPU per tick without start-up.
        self.warm_t = min(WARMUP_S, 0.25 * scenario.duration)
        self.warm: dict[int, float] | None = None
        self.warm_sim: tuple[int, float] = (0, 0.0)
        self.silent: set[int] = set()   # live robots whose answer to the last tick never came
        self.killed: list[Child] = []
        print(f'[coverage] {scenario.name}: {scenario.n_robots} robots, {mode}, '
              f'{scenario.duration} s sim time, ROS_DOMAIN_ID={self.env["ROS_DOMAIN_ID"]}, '
              f'output {out}', flush=True)

    def start(self) -> tuple[Child, Child]:
        """Start the runner's own node first (so it has discovered the graph by the first
        tick), then every process, the simulator last; (recorder, simulator).
        """
        run, placement = self.run, self.placement
        if self.fork_server:
            # every node module of the run imported once (see coverage_sim.tools.forkserver)
            modules = dict.fromkeys(c.module for c in self.commands)
            run.start_forks([*modules, *([LIVE_MODULE] if self.live is not None else [])])
        if placement is not None:   # the runner is the operator's console, beside the sim
            enter_netns(placement.host_of('runner').netns)
            if placement.server is not None:
                run.start_command('discovery_server', 'discovery', placement.server_command(),
                                  run.host_env('discovery')[1])
        self.watcher = ProgressWatcher(run.host_env('runner')[1], self.scenario,
                                       show=self.progress, key=self.key)
        started = [run.launch(c) for c in self.commands[:-1]]
        if self.live is not None:
            host, port = self.live
            run.start('live_view', 'live', LIVE_MODULE, [
                '-p', f'robot_count:={self.scenario.n_robots}', '-p', f'host:={host}',
                '-p', f'port:={port}', '-p', 'use_sim_time:=true'])
        return started[0], run.launch(self.commands[-1])

    def supervise(self, recorder: Child, simulator: Child) -> int:
        """Follow the run until the simulator ends: the progress line, the warm-up snapshot,
        the faults as their time comes, processes that exit. The exit code so far (0, or 1
        when the simulator or the recorder failed).
        """
        assert self.watcher is not None
        while True:
            self.watcher.poll(0.2)
            sim_t = float(self.watcher.sim.get('t', -1.0))
            if self.warm is None and sim_t >= self.warm_t:
                # The runner's own CPU too (its watcher takes the agents' status).
                pids = [os.getpid(), *(c.process.pid for c in self.run.children)]
                if self.run.forks is not None:
                    pids.append(self.run.forks.process.pid)
                self.warm = {pid: u[0] for pid in pids if (u := process_usage(pid)) is not None}
                self.warm_sim = (int(self.watcher.sim['tick']),
                                 float(self.watcher.sim.get('cpu_s', 0.0)))
            while self.pending and sim_t >= self.pending[0].t:
                self.inject(self.pending.pop(0), sim_t)
            sim_rc = simulator.process.poll()
            if recorder.process.poll() is not None:
                print(f'\n[coverage] ERROR: the recorder exited with code '
                      f'{recorder.process.returncode}; see {self.out}/logs/recorder.log',
                      file=sys.stderr)
                return 1
            self.report_exits()
            if sim_rc is not None:
                if sim_rc != 0:
                    why = last_error(self.out / 'logs' / 'simulator.log')
                    print(f'\n[coverage] ERROR: the simulator exited with code {sim_rc}'
                          + (f' ({why})' if why else '') + f'; see {self.out}/logs/simulator.log',
                          file=sys.stderr)
                    self.dump_stacks()
                    return 1
                return 0

    def dump_stacks(self) -> None:
        """Have every live agent write the stacks of its threads to its log (DUMP_SIGNAL):
        what each was doing when the run failed.
        """
        live = [c for c in self.run.children if c.role == 'agent' and c.process.poll() is None]
        for c in live:
            c.process.send_signal(DUMP_SIGNAL)
        if live:
            time.sleep(0.3)
            print(f'[coverage] the stacks of the {len(live)} live agent process(es) at that '
                  f'moment are in their logs', file=sys.stderr)

    def host_of(self, target: str) -> tuple[int, ...] | None:
        """The robots of the process hosting ``target`` (robot_<i>); None for other roles."""
        if not target.startswith('robot_'):
            return None
        rid = int(target.split('_')[1])
        return next(g for g in self.groups if rid in g)

    def inject(self, fault: Fault, sim_t: float) -> None:
        """Act out ``fault`` on the live processes it targets (a restart: on none)."""
        group = self.host_of(fault.target)
        live = [c for c in self.run.children if c.process.poll() is None and
                (c.robots == group if group else c.name == fault.target)]
        print(f'\n[coverage] fault at t={sim_t:.2f} s: {fault.action} {fault.target}'
              + (f' (process hosting robots {list(group)})' if group and len(group) > 1
                 else ''), file=sys.stderr)
        if fault.action == 'restart':
            if live:
                print(f'[coverage] {fault.target} is running; not restarted', file=sys.stderr)
            elif group:
                self.run.launch(agent_command(group, self.paths['agents'],
                                              self.robots_per_process > 1))
                self.restarted.extend(group)
            return
        for c in live:
            c.process.send_signal(FAULT_SIGNALS[fault.action])
            if fault.action in ('kill', 'term'):
                # Reaped before the run goes on: a restart due in the same poll (a lockstep run
                # outpaces the watcher) must see it dead, and so must the check of the
                # recorder. A recorder SIGTERMed 0.4 s of wall time before a fast lockstep run
                # ended was still closing its bag when the simulator was seen done: the run
                # said 0 with the bag's last 2.65 s missing (1 test in 6).
                try:
                    c.process.wait(timeout=KILL_REAP_TIMEOUT)
                except subprocess.TimeoutExpired:
                    print(f'[coverage] {c.name} not reaped {KILL_REAP_TIMEOUT} s after '
                          f'SIG{fault.action.upper()}', file=sys.stderr)

    def report_exits(self) -> None:
        """Say once of each agent, visualizer, live view or discovery server that exited; the
        robots of an agent process that exited are dropped from the run.
        """
        for c in self.run.children:
            if c.reported or c.process.poll() is None:
                continue
            if c.role == 'agent':
                c.reported = True
                self.dropped.extend(c.robots)
                print(f'\n[coverage] agent {c.name} exited with code {c.process.returncode}; '
                      f'the swarm goes on without it (see logs/{c.name}.log)', file=sys.stderr)
            elif c.role in ('visualizer', 'live', 'discovery'):
                c.reported = True
                print(f'\n[coverage] {c.name} exited with code {c.process.returncode}; the '
                      f'run goes on without it (see logs/{c.name}.log)', file=sys.stderr)

    def measure(self) -> None:
        """CPU and peak memory of the runner and of every live process, per role, while they
        still run (an agent whose odometry stopped exits after its timeout).
        """
        own = process_usage(os.getpid())
        if own is not None:
            self.usage['runner'] = {'cpu_s': own[0], 'peak_mb': [own[1]], 'robots': 0,
                                    'cpu_s_steady': own[0] - self.warm[os.getpid()]
                                    if self.warm is not None else 0.0}
        forks = self.run.forks
        processes = [(c.role, c.process.pid, c.robots) for c in self.run.children
                     if c.process.poll() is None]
        if forks is not None:   # its CPU is the imports every process would make
            processes.append(('forkserver', forks.process.pid, ()))
        for name, pid, robots in processes:
            usage = process_usage(pid)
            if usage is None:
                continue
            role = self.usage.setdefault(name, {'cpu_s': 0.0, 'peak_mb': [], 'robots': 0,
                                                'cpu_s_steady': 0.0})
            role['cpu_s'] += usage[0]
            if self.warm is not None and pid in self.warm:
                role['cpu_s_steady'] += usage[0] - self.warm[pid]
            role['peak_mb'].append(usage[1])
            role['robots'] += len(robots)

    def wait_for_last_answers(self) -> None:
        """Every live agent answers the last tick before anyone is stopped, so the bag holds
        each robot's answer to every tick (in real time: to one of the ticks of the last
        FINAL_ANSWER_SLACK_S and status period); then the progress line of the end.
        """
        assert self.watcher is not None
        sim = self.watcher.sim
        last = int(sim.get('tick', -1))
        if self.mode == 'realtime':   # and an agent's statuses are a status period apart
            last -= round((FINAL_ANSWER_SLACK_S + REALTIME_STATUS_PERIOD) *
                          self.scenario.control_rate)
        live = set(range(self.scenario.n_robots)) - set(self.dropped) - \
            {int(i) for i in sim.get('dropped', [])}
        self.silent = self.watcher.wait_for_answers(last, live, FINAL_ANSWER_TIMEOUT)
        if self.silent:
            later = ' or a later one' if self.mode == 'realtime' else ''
            print(f'[coverage] robot(s) {sorted(self.silent)} did not answer tick {last}{later} '
                  f'within {FINAL_ANSWER_TIMEOUT:.0f} s', file=sys.stderr)
        self.watcher.draw(last=True)

    def stop(self) -> None:
        """Stop every process: agents, simulator, visualizer and live view; then the recorder
        (it gets RECORDER_CLOSE_TIMEOUT to close its bag); the discovery server last.
        """
        if self.watcher is not None:
            self.watcher.close()
        time.sleep(0.5)  # let the recorder take the last messages
        children = self.run.children
        self.run.stop([c for c in children if c.role == 'agent'] +
                      [c for c in children if c.role in ('simulator', 'visualizer', 'live')])
        self.killed = self.run.stop([c for c in children if c.role == 'recorder'],
                                    RECORDER_CLOSE_TIMEOUT)
        self.run.stop([c for c in children if c.role == 'discovery'])
        self.run.close_forks()

    def report(self, code: int) -> int:
        """Analyse the bag, write summary.json with what the runner measured, print the last
        line; the run's exit code.
        """
        from coverage_sim.tools.report import analyze

        out = self.out
        recorder_gone = [c for c in self.run.children
                         if c.role == 'recorder' and c.name in self.run.gone]
        if recorder_gone and code == 0:
            # It died between the last check of the supervision and the stop: whatever came
            # after is not in the bag.
            print(f'[coverage] ERROR: the recorder exited with code '
                  f'{recorder_gone[0].process.returncode} before the run stopped it; the bag '
                  f'may miss the end of the run; see {out}/logs/recorder.log', file=sys.stderr)
            code = 1
        bag_closed = (out / 'bag' / 'metadata.yaml').is_file() and not self.killed
        if not bag_closed:
            print('[coverage] ERROR: the recorder did not close the bag'
                  + (f' within {RECORDER_CLOSE_TIMEOUT:.0f} s and was killed'
                     if self.killed else '') + f'; see {out}/logs/recorder.log',
                  file=sys.stderr)
            code = code or 1
        wall = time.monotonic() - self.wall0
        try:
            result = analyze(out / 'bag', out, key=self.key)
        except Exception as exc:  # noqa: BLE001 - report, keep the exit code meaningful
            print(f'[coverage] could not analyse the bag: {exc}', file=sys.stderr)
            return code or 1
        result.update(self.facts(result, wall, bag_closed, code))
        missing = {t: c['missing'] for t, c in result['messages'].items() if c['missing']}
        if missing:
            print(f'[coverage] WARNING: messages missing from the bag (expected - recorded): '
                  f'{missing}', file=sys.stderr)
        result['messages_missing'] = sum(missing.values())
        (out / 'summary.json').write_text(json.dumps(result, indent=2) + '\n')
        for line in [*lateness_report(result),
                     *speed_report(result, self.scenario.agent(0).v_max)]:
            print(line, file=sys.stderr)
        rtf = result['real_time_factor']
        print(f'[coverage] done in {wall:.1f} s wall (real-time factor '
              f'{rtf if rtf is None else round(rtf, 2)}): MSE {result["mse_initial"]:.3g} -> '
              f'{result["mse_final"]:.3g} m^2, collisions {result["collisions"]}; '
              f'results in {out}', flush=True)
        return code

    def facts(self, result: dict[str, Any], wall: float, bag_closed: bool,
              code: int) -> dict[str, Any]:
        """What the runner adds to the analysis of the bag in summary.json."""
        sim = self.watcher.sim if self.watcher is not None else {}
        sim_wall = float(sim.get('wall_s', 0.0))
        if 'cpu_s' in sim:   # the simulator reports its own CPU: it has exited
            self.usage['simulator'] = {'cpu_s': float(sim['cpu_s']),
                                       'peak_mb': [float(sim['peak_mb'])], 'robots': 0,
                                       'cpu_s_steady': float(sim['cpu_s']) - self.warm_sim[1]}
        steady_ticks = int(sim.get('tick', 0)) - self.warm_sim[0] if sim and self.warm else 0
        recorders = [c for c in self.run.children if c.role == 'recorder']
        # The real-time factor of the simulation itself: sim time over the wall time from
        # tick 0 to the last tick (start-up and shutdown are in wall_time_s).
        return {
            'wall_time_s': wall, 'mode': self.mode, 'simulation_wall_time_s': sim_wall,
            'real_time_factor': result['sim_time_s'] / sim_wall if sim_wall > 0 else None,
            'dropped_robots': sorted(set(self.dropped) | set(result['dropped_robots'])),
            'restarted_robots': sorted(set(self.restarted)),
            'bag_closed': bag_closed,
            'recorder_exit_code': recorders[0].process.returncode if recorders else None,
            'robots_per_process': self.robots_per_process,
            'fork_server': self.fork_server,
            # live robots whose status for the last tick the runner never heard
            'silent_at_end': sorted(self.silent),
            'hosts': describe(self.placement) if self.placement is not None else None,
            # the team key's path (the key itself is in no file but that one)
            'key_file': self.key.path if self.key is not None else None,
            # CPU seconds and peak RSS [MB] per role, of the processes alive at the end;
            # cpu_s_steady: over the last steady_ticks ticks (start-up excluded).
            'steady_ticks': steady_ticks,
            'processes': {role: {'cpu_s': u['cpu_s'], 'cpu_s_steady': u['cpu_s_steady'],
                                 'peak_mb_max': max(u['peak_mb']),
                                 'peak_mb_mean': sum(u['peak_mb']) / len(u['peak_mb']),
                                 'count': len(u['peak_mb']), 'robots': u['robots']}
                          for role, u in self.usage.items()},
            # wall seconds each process took to exit after the runner's SIGINT, the slowest
            # first; and the ones it had to kill (10 s later; the recorder: 120 s)
            'exit_after_sigint_s': dict(sorted(self.run.exit_times.items(),
                                               key=lambda item: -item[1])),
            'killed_at_stop': list(self.run.killed),
            'exit_code': code}


def execute(scenario: Scenario, out: Path, mode: str, progress: bool = True,
            domain_id: int | None = None, faults: list[Fault] | None = None,
            robots_per_process: int = 1, markers: bool = True,
            live: tuple[str, int] | None = None, placement: Placement | None = None,
            key_file: str | Path | None = None, fork_server: bool = True) -> int:
    """Run the scenario; returns the exit code (0 ok, 1 simulator/recorder failure, 130 ^C).

    ``faults`` are injected when the simulator's clock passes their time (see :class:`Fault`);
    a fault on robot_<i> acts on the process hosting it (in container mode, with its
    co-hosted robots). ``robots_per_process`` K > 1 hosts K agent nodes per process
    (agent_container). ``markers`` starts the visualization node (markers on
    /coverage/markers, recorded); the simulator does not wait for it. ``live`` (host, port)
    serves the markers and the odometry to the Foxglove app over WebSocket. ``placement``
    (--hosts) starts each process on its host (``ip netns exec``, the host's DDS profile) and
    moves the runner's own node into the simulator's network namespace. ``key_file``: the
    team's key (default: a new one in the run directory; none when the scenario says
    ``authentication: off``). ``fork_server``: the node processes on this machine are forks
    of one that imported their modules (:mod:`coverage_sim.tools.forkserver`), else each is
    ``python -m MODULE``.
    """
    session = Session(scenario, out, mode, progress, domain_id, faults, robots_per_process,
                      markers, live, placement, key_file, fork_server)
    stop = _stopper(session)
    previous_term = signal.signal(signal.SIGTERM, stop)
    # SIGINT (Ctrl-C, kill -INT) stops the run even when the runner was started with SIGINT
    # ignored (a shell's background job is).
    previous_int = signal.signal(signal.SIGINT, stop)
    code = 0
    try:
        code = session.supervise(*session.start())
    except KeyboardInterrupt:
        print('\n[coverage] interrupted; stopping every process', file=sys.stderr)
        code = 130
    finally:
        session.measure()
        if session.watcher is not None and code == 0:
            session.wait_for_last_answers()
        session.stop()
        signal.signal(signal.SIGTERM, previous_term)
        signal.signal(signal.SIGINT, previous_int)
    return session.report(code)


def last_error(log: Path) -> str:
    """The message of the last ERROR line of a node's log ('' when there is none): why it
    ended, in the runner's own output.
    """
    try:
        lines = log.read_text(errors='replace').splitlines()
    except OSError:
        return ''
    for line in reversed(lines):
        if line.startswith('[ERROR]'):
            return line.split(']: ', 1)[-1].strip()
    return ''


def speed_report(result: dict[str, Any], v_max: float) -> list[str]:
    """A warning when a robot's true speed went beyond SPEED_SLACK over the team's ``v_max``
    (none without a limit): the robots' driver applies no speed limit of its own, so this
    says that commands drove a robot faster than its controller allows (tracking on a
    noisy estimate overshoots by a few per cent).
    """
    fastest = result.get('max_abs_v')
    if not v_max > 0.0 or not isinstance(fastest, (int, float)) or \
            not fastest > (1.0 + SPEED_SLACK) * v_max:
        return []
    return [f'[coverage] WARNING: a robot drove at {fastest:.3f} m/s, {fastest / v_max:.2f} '
            f'times its v_max of {v_max:g} m/s (max_abs_v in summary.json; `coverage analyze '
            f"DIR` draws each robot's v in figures/torques_velocities.png)"]


def lateness_report(result: dict[str, Any]) -> list[str]:
    """The lines a real-time run's report adds about its commands' lateness (none in
    lockstep, where no command is late): the share that came within one period and, below
    KEPT_UP from START_UP_S on, a warning that says what it means and what lowers the cost.
    """
    from coverage_sim.record.analysis import START_UP_S

    within = result.get('within_one_period')
    if result.get('mode') != 'realtime' or within is None:
        return []
    later = result.get('within_one_period_from_start_up')
    lines = [f'[coverage] real time: {100 * within:.1f} % of the commands came within one '
             f'period' + (f' ({100 * later:.1f} % from t = {START_UP_S:g} s)'
                          if later is not None else '')]
    if (later if later is not None else within) < KEPT_UP:
        lines.append('[coverage] WARNING: the machine did not keep up: late commands leave '
                     "the robots on older commands or stopped by the driver's timeout (jerky "
                     'motion, slower coverage than in lockstep)'
                     + ('; container mode (--robots-per-process K) receives each state once '
                        'per process' if result.get('robots_per_process', 1) == 1 else '')
                     + '; `coverage bench --only 4,7` measures the machine; see '
                     'docs/architecture.md, known limitations')
    return lines
