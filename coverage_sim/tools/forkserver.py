"""A fork server for the processes of a run: Python, rclpy and the node modules imported once,
each node process a fork of it.

Every node process of a run imports the same modules before its node exists: rclpy (its C
extension and the libraries under it), the message packages (numpy through them), the
project's own. That is about 1 s of CPU per process, most of a process's start: at N = 50 one
process per robot on 2 cores, 52 processes took 31-41 s to come up, all of it CPU. The fork
server is one process that imports them and then forks a process per node on request. A fork
is a copy of a process that has imported everything and started nothing: no rclpy context,
no DDS participant, no thread of its own (numpy's BLAS is held to one thread, so there is
none of its pool either, in the server or in the nodes, which do no linear algebra). Each
child then is what ``python -m MODULE --ros-args ...`` would be: its own PID, environment,
arguments (``sys.argv``) and log; it runs ``MODULE.main()`` and exits with its code.

The protocol is JSON lines. On stdin, a request ``{"module", "args", "env", "log", "name"}``
(log: the file its output is appended to; name: the process's name as ps -o comm and top show
it, e.g. robot_3, for the command line of every child is the server's); on stdout,
``{"pid": P}`` for it (or ``{"error": "..."}``), and ``{"exit": P, "code": C}`` when a child
ends (C as subprocess's returncode: -N for a signal N). The end of stdin ends the server (its
children get SIGTERM from the parent-death signal they set). The server ignores SIGINT (a
Ctrl-C at the terminal reaches every process of the group, and the runner stops the children
itself).

``python -m coverage_sim.tools.forkserver MODULE [MODULE ...]``: the modules to import first.
"""

from __future__ import annotations

import gc
import importlib
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable
from typing import IO, Any

PR_SET_PDEATHSIG = 1
PR_SET_NAME = 15


def _prctl(option: int, value: int | bytes) -> None:
    """Linux's prctl(option, value) for this process; nothing where there is no libc."""
    try:
        import ctypes
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(option, value)
    except (OSError, AttributeError):
        pass


def _set_name(name: str) -> None:
    """Name the process (what ps -o comm, top and /proc/PID/comm show: its first 15 bytes);
    its command line stays the server's.
    """
    _prctl(PR_SET_NAME, name.encode()[:15])


def die_with_parent(parent: int | None = None) -> None:
    """In a child: SIGTERM when its parent ends (Linux's parent-death signal); with the
    ``parent`` PID, also when the parent ended before the signal was set.
    """
    _prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if parent is not None and os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGTERM)


def _child(request: dict[str, Any], parent: int) -> int:
    """In a forked child of ``parent``: become the node process of ``request``; returns its
    exit code.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    die_with_parent(parent)
    if request.get('name'):
        _set_name(request['name'])
    log = os.open(request['log'], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    os.close(null)
    os.environ.clear()
    os.environ.update(request['env'])
    module = request['module']
    sys.argv = [module, *request['args']]   # as python -m MODULE ARGS has it
    try:
        code = importlib.import_module(module).main()
    except SystemExit as exc:
        code = exc.code
    except BaseException:   # noqa: BLE001 - what python -m prints for an uncaught error
        traceback.print_exc()
        code = 1
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` runs (a zombie, ended but not yet reaped, does not)."""
    try:
        stat = open(f'/proc/{pid}/stat').read()  # noqa: SIM115, PTH123 - /proc
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] not in ('Z', 'X')


def _send(message: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(message) + '\n')
    sys.stdout.flush()


def _reap(children: set[int]) -> None:
    """Report the children that ended."""
    while children:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        children.discard(pid)
        _send({'exit': pid, 'code': os.waitstatus_to_exitcode(status)})


def serve(preload: list[str]) -> int:
    """Import ``preload``, then fork a child per request until stdin ends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Before numpy is imported (by the message packages): a BLAS thread pool in the server
    # would be threads at every fork. The children get the run's environment back.
    os.environ['OPENBLAS_NUM_THREADS'] = os.environ['OMP_NUM_THREADS'] = '1'
    for module in preload:
        importlib.import_module(module)
    # What the imports made is the children's for good: out of the collector's sight, so no
    # collection in a child walks (and copies, page by page) the server's objects.
    gc.freeze()
    _send({'ready': len(preload)})
    children: set[int] = set()
    server = os.getpid()
    stdin = sys.stdin.buffer
    pending = b''
    # A child's end wakes the loop (SIGCHLD through a wake-up pipe): no polling while idle.
    wake, woken = os.pipe()
    os.set_blocking(woken, False)
    signal.set_wakeup_fd(woken)
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)
    while True:
        readable, _, _ = select.select([stdin, wake], [], [])
        if wake in readable:
            os.read(wake, 4096)
        _reap(children)
        if stdin not in readable:
            continue
        chunk = os.read(stdin.fileno(), 65536)
        if not chunk:
            return 0
        pending += chunk
        while b'\n' in pending:
            line, pending = pending.split(b'\n', 1)
            try:
                request = json.loads(line)
                sys.stdout.flush()
                pid = os.fork()
            except (ValueError, OSError) as exc:
                _send({'error': f'{type(exc).__name__}: {exc}'})
                continue
            if pid == 0:
                code = 1
                try:
                    signal.set_wakeup_fd(-1)
                    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
                    os.close(wake)
                    os.close(woken)
                    code = _child(request, server)
                finally:
                    try:
                        sys.stdout.flush()
                        sys.stderr.flush()
                    finally:
                        os._exit(code & 0xFF if code >= 0 else 1)
            children.add(pid)
            _send({'pid': pid})


class ForkedProcess:
    """A node process the server forked, as much of subprocess.Popen as a run uses: its
    ``pid``, ``poll()``, ``wait()``, ``send_signal()``, ``kill()`` and ``returncode``.
    """

    def __init__(self, server: ForkServer, pid: int) -> None:
        self.server = server
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        """The exit code once the process has ended, else None."""
        if self.returncode is None:
            self.returncode = self.server.exit_code(self.pid, 0.0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the end; subprocess.TimeoutExpired after ``timeout`` [s]."""
        if self.returncode is None:
            code = self.server.exit_code(self.pid, math.inf if timeout is None else timeout)
            if code is None:
                raise subprocess.TimeoutExpired(f'forked {self.pid}', timeout or 0.0)
            self.returncode = code
        return self.returncode

    def send_signal(self, signum: int) -> None:
        """Signal the process, unless it has ended (its PID may be another's by now)."""
        if self.poll() is None:
            os.kill(self.pid, signum)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The runner's side of the server: started with :meth:`start`, asked for processes
    with :meth:`spawn`, ended by :meth:`close` (or with the runner: parent-death signal).
    """

    def __init__(self, process: subprocess.Popen[bytes]) -> None:
        self.process = process
        self._exits: dict[int, int] = {}
        self._pending = b''
        self._ended = False   # the server's output ended: it exited
        self._lock = threading.Lock()

    @classmethod
    def start(cls, command: list[str], env: dict[str, str], log: IO[bytes],
              preexec: Callable[[], None] | None, timeout: float = 60.0) -> ForkServer:
        """Start the server (``command``: ``python -m coverage_sim.tools.forkserver
        MODULE...``, maybe through setpriv) and wait until it has imported its modules; its
        own errors go to ``log``. RuntimeError if it does not come up within ``timeout`` [s].
        """
        proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=log, env=env, preexec_fn=preexec)
        server = cls(proc)
        reply = server._reply(timeout)
        if reply is None or 'ready' not in reply:
            server.close()
            raise RuntimeError(f'the fork server did not come up within {timeout:.0f} s '
                               f'(exit code {proc.poll()})')
        return server

    def spawn(self, module: str, args: list[str], env: dict[str, str], log: str,
              name: str = '', timeout: float = 30.0) -> ForkedProcess:
        """A process running ``module``'s main() with ``args``, ``env``, output to ``log``,
        named ``name`` (/proc/PID/comm).
        """
        request = json.dumps({'module': module, 'args': args, 'env': env, 'log': log,
                              'name': name})
        with self._lock:
            assert self.process.stdin is not None
            try:
                self.process.stdin.write(request.encode() + b'\n')
                self.process.stdin.flush()
            except OSError as exc:   # it has ended
                raise RuntimeError(f'the fork server could not start {module}: it has '
                                   f'ended ({exc})') from exc
            reply = self._reply(timeout)
        if reply is None or 'pid' not in reply:
            why = reply.get('error') if reply else f'no answer within {timeout:.0f} s'
            raise RuntimeError(f'the fork server could not start {module}: {why}')
        return ForkedProcess(self, int(reply['pid']))

    def exit_code(self, pid: int, timeout: float) -> int | None:
        """The exit code of the child ``pid``, waiting up to ``timeout`` [s] for it. When
        the server itself has ended, nobody can say: -SIGTERM (its parent-death signal) once
        the process is gone.
        """
        deadline = time.monotonic() + timeout
        with self._lock:
            while pid not in self._exits:
                left = deadline - time.monotonic()
                if self._ended:
                    if not _alive(pid):
                        return -signal.SIGTERM
                    if left <= 0.0:
                        break
                    time.sleep(min(left, 0.02))
                elif not self._read(max(0.0, min(left, 0.1))) and left <= 0.0:
                    break
            return self._exits.get(pid)

    def close(self) -> None:
        """End the server (its children still running get SIGTERM)."""
        if self.process.stdin is not None and not self.process.stdin.closed:
            try:
                self.process.stdin.close()
            except OSError:
                pass
        try:
            self.process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()

    def _reply(self, timeout: float) -> dict[str, Any] | None:
        """The next message that is not an exit, waiting up to ``timeout`` [s]."""
        deadline = time.monotonic() + timeout
        while True:
            line = self._line()
            if line is not None:
                return line
            left = deadline - time.monotonic()
            if left <= 0.0 or self._ended:
                return None
            self._read(min(left, 0.5), keep=True)

    def _line(self) -> dict[str, Any] | None:
        """The next complete message in the buffer that is not an exit (exits are kept)."""
        while b'\n' in self._pending:
            raw, self._pending = self._pending.split(b'\n', 1)
            message = json.loads(raw)
            if 'exit' in message:
                self._exits[int(message['exit'])] = int(message['code'])
                continue
            return dict(message)
        return None

    def _read(self, timeout: float, keep: bool = False) -> bool:
        """Read what the server wrote within ``timeout`` [s]; False when nothing came.
        Exits are taken at once; other messages stay buffered when ``keep``.
        """
        out = self.process.stdout
        assert out is not None
        readable, _, _ = select.select([out], [], [], timeout)
        if not readable:
            return False
        chunk = os.read(out.fileno(), 65536)
        if not chunk:
            self._ended = True
            return False
        self._pending += chunk
        if not keep:
            # exits only: a reply nobody waits for cannot come outside spawn()
            while self._line() is not None:
                pass
        return True


if __name__ == '__main__':
    sys.exit(serve(sys.argv[1:]))
