"""The processes of a run: starting them (on their host), stopping them (SIGINT, then
SIGKILL after a timeout, naming the ones killed) and reading their CPU and memory from /proc.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from coverage_sim.tools.forkserver import ForkedProcess, ForkServer, die_with_parent
from coverage_sim.tools.hosts import Placement
from coverage_sim.tools.run_setup import NodeCommand
from coverage_sim.world.scenario import Scenario

#: util-linux's setpriv (part of every Debian and Ubuntu base system): it sets the parent-death
#: signal of the process it becomes and execs the command, so no Python code runs in a child
#: between fork and exec. The runner's own node has DDS threads running while it starts the
#: processes, and Python code there (a preexec_fn) is unsafe with threads (a lock another
#: thread held at the fork is never released in the child) and costs a full fork per child
#: (at N = 50 under load: 0.15 s a process, 7.7 s in all).
SETPRIV = shutil.which('setpriv')


def dying_with_parent(cmd: list[str]) -> tuple[list[str], Callable[[], None] | None]:
    """``cmd`` as started so that the process gets SIGTERM when the runner's thread that
    started it ends, however it ends (Linux's parent-death signal), and the preexec_fn that
    needs: through setpriv (its PID is the command's: setpriv execs it), or without it by
    :func:`~coverage_sim.tools.forkserver.die_with_parent` in the child.
    """
    if SETPRIV is not None:
        return [SETPRIV, '--pdeathsig', 'TERM', '--', *cmd], None
    return cmd, die_with_parent


@dataclass
class Child:
    """A process of the run."""

    name: str
    process: subprocess.Popen[bytes] | ForkedProcess
    log: IO[bytes]
    role: str
    reported: bool = False
    robots: tuple[int, ...] = ()   # the robots an agent process hosts


@dataclass
class Run:
    """A run in progress; see :func:`execute`."""

    scenario: Scenario
    out: Path
    env: dict[str, str]
    children: list[Child] = field(default_factory=list)
    placement: Placement | None = None   # --hosts: which host runs which process
    #: process name -> wall seconds it took to exit after :meth:`stop` signalled it
    exit_times: dict[str, float] = field(default_factory=dict)
    #: the processes :meth:`stop` had to kill
    killed: list[str] = field(default_factory=list)
    #: the processes :meth:`stop` found already exited (nothing stopped them: they died)
    gone: list[str] = field(default_factory=list)
    #: the fork server the node processes on this machine start from (:meth:`start_forks`)
    forks: ForkServer | None = None

    def host_env(self, role: str, robots: tuple[int, ...] = ()
                 ) -> tuple[list[str], dict[str, str]]:
        """The command prefix and environment of a process of ``role`` (hosting ``robots``):
        none and the run's, or with --hosts ``ip netns exec`` and its host's.
        """
        if self.placement is None:
            return [], self.env
        host = self.placement.host_of(role, robots)
        return host.prefix, self.placement.environment(host, self.env, self.out / 'hosts', role)

    def start_forks(self, preload: list[str]) -> None:
        """Start the fork server (:mod:`coverage_sim.tools.forkserver`) with ``preload``
        imported: the node processes :meth:`start` starts on this machine are forks of it.
        Its own output goes into logs/forkserver.log.
        """
        log = open(self.out / 'logs' / 'forkserver.log', 'ab')  # noqa: SIM115 - closed below
        command, preexec = dying_with_parent(
            [sys.executable, '-m', 'coverage_sim.tools.forkserver', *preload])
        try:
            self.forks = ForkServer.start(command, self.env, log, preexec)
        finally:
            log.close()

    def close_forks(self) -> None:
        """End the fork server, if there is one."""
        if self.forks is not None:
            self.forks.close()
            self.forks = None

    def start(self, name: str, role: str, module: str, ros_args: list[str],
              robots: tuple[int, ...] = ()) -> Child:
        """Start one node process (on its host), its output into logs/<name>.log: a fork of
        the fork server when there is one and the process runs on this machine, else
        ``python -m module``.
        """
        prefix, env = self.host_env(role, robots)
        if self.forks is not None and not prefix:
            path = self.out / 'logs' / f'{name}.log'
            log = open(path, 'ab')  # noqa: SIM115 - closed in stop
            process = self.forks.spawn(module, ['--ros-args', *ros_args], env, str(path),
                                       name=name)
            child = Child(name, process, log, role, robots=robots)
            self.children.append(child)
            return child
        return self.start_command(name, role, [*prefix, sys.executable, '-m', module,
                                               '--ros-args', *ros_args], env, robots)

    def start_command(self, name: str, role: str, cmd: list[str], env: dict[str, str],
                      robots: tuple[int, ...] = ()) -> Child:
        """Start the process ``cmd``, its output into logs/<name>.log."""
        # Appending: a restarted agent continues its log.
        log = open(self.out / 'logs' / f'{name}.log', 'ab')  # noqa: SIM115 - closed in stop
        command, preexec = dying_with_parent(cmd)
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env,
                                stdin=subprocess.DEVNULL, preexec_fn=preexec)
        child = Child(name, proc, log, role, robots=robots)
        self.children.append(child)
        return child

    def launch(self, command: NodeCommand) -> Child:
        """Start the process of one :class:`NodeCommand`."""
        return self.start(command.name, command.role, command.module, list(command.ros_args),
                          command.robots)


    def stop(self, children: list[Child], timeout: float = 10.0) -> list[Child]:
        """SIGINT the given processes, SIGKILL those still alive after ``timeout``; returns
        the ones that had to be killed. How long each took to exit after the signal
        [s] goes into :attr:`exit_times` (for the ones killed: the timeout); the ones that
        had exited before it, into :attr:`gone`.
        """
        signalled = time.monotonic()
        for c in children:
            if c.process.poll() is None:
                c.process.send_signal(signal.SIGCONT)   # a stopped process cannot exit
                c.process.send_signal(signal.SIGINT)
                self.exit_times[c.name] = timeout
            else:
                self.gone.append(c.name)
        deadline = signalled + timeout
        waiting = [c for c in children if c.name in self.exit_times and
                   c.process.returncode is None]
        while waiting and time.monotonic() < deadline:
            time.sleep(0.02)
            for c in [c for c in waiting if c.process.poll() is not None]:
                self.exit_times[c.name] = time.monotonic() - signalled
                waiting.remove(c)
        for c in waiting:
            self.killed.append(c.name)
            c.process.kill()
            c.process.wait()
            print(f'[coverage] {c.name} did not exit within {timeout:.0f} s of SIGINT and '
                  f'was killed (see logs/{c.name}.log)', file=sys.stderr)
        for c in children:
            c.log.close()
        return waiting


def process_usage(pid: int) -> tuple[float, float] | None:
    """(CPU seconds, peak resident memory in MB) of a live process, from /proc."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        status = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return None
    cpu = (int(stat[11]) + int(stat[12])) / os.sysconf('SC_CLK_TCK')
    peak = next((int(line.split()[1]) / 1024 for line in status.splitlines()
                 if line.startswith('VmHWM:')), 0.0)
    return cpu, peak
