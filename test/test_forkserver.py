"""The fork server the runner starts node processes from (real processes, no ROS)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from coverage_sim.tools.forkserver import ForkServer

MODULES = Path(__file__).resolve().parent / 'fork_modules'


@pytest.fixture
def server(tmp_path):
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join([str(MODULES),
                                                       os.environ.get('PYTHONPATH', '')]),
           'FORK_SERVER_ONLY': 'yes'}
    with open(tmp_path / 'server.log', 'ab') as log:
        forks = ForkServer.start([sys.executable, '-m', 'coverage_sim.tools.forkserver',
                                  'fork_child'], env, log, None)
    yield forks
    forks.close()


def child_env(value: str) -> dict[str, str]:
    return {'PATH': os.environ.get('PATH', ''), 'FORK_TEST_VALUE': value,
            'PYTHONPATH': str(MODULES)}


def test_a_child_is_the_module_run_with_its_own_arguments_environment_and_log(server,
                                                                                tmp_path):
    log = tmp_path / 'child.log'
    log.write_text('before\n')
    child = server.spawn('fork_child', ['3'], child_env('a'), str(log))
    assert child.wait(timeout=20) == 3 and child.poll() == 3
    text = log.read_text()
    assert text.startswith('before\n')                      # appended, as a restart's log
    assert "argv ['3'] value a inherited None" in text       # the request's, not the server's
    assert f'ppid {server.process.pid}' in text
    # one server, many children, each its own process and code
    others = [server.spawn('fork_child', [str(k)], child_env(str(k)), str(tmp_path / f'{k}'))
              for k in range(5)]
    assert [c.wait(timeout=20) for c in others] == list(range(5))
    assert len({c.pid for c in others} | {child.pid}) == 6


def test_a_child_that_fails_or_is_signalled_says_so_as_subprocess_would(server, tmp_path):
    failing = server.spawn('fork_child', ['raise'], child_env('x'), str(tmp_path / 'f.log'))
    assert failing.wait(timeout=20) == 1
    assert 'RuntimeError: the child failed' in (tmp_path / 'f.log').read_text()
    missing = server.spawn('no_such_module', [], child_env('x'), str(tmp_path / 'm.log'))
    assert missing.wait(timeout=20) == 1
    assert 'ModuleNotFoundError' in (tmp_path / 'm.log').read_text()
    sleeper = server.spawn('fork_child', ['sleep', '30'], child_env('x'), str(tmp_path / 's'))
    with pytest.raises(subprocess.TimeoutExpired):
        sleeper.wait(timeout=0.3)
    assert sleeper.poll() is None
    sleeper.send_signal(signal.SIGTERM)                  # its own handler: exit code 7
    assert sleeper.wait(timeout=20) == 7
    killed = server.spawn('fork_child', ['sleep', '30'], child_env('x'), str(tmp_path / 'k'))
    time.sleep(0.2)
    killed.kill()
    assert killed.wait(timeout=20) == -signal.SIGKILL
    killed.kill()                                        # ended: its PID is not signalled


def test_the_server_ignores_sigint_and_its_end_ends_its_children(server, tmp_path):
    child = server.spawn('fork_child', ['sleep', '60'], child_env('x'), str(tmp_path / 'c'),
                         name='robot_7')
    comm = Path(f'/proc/{child.pid}/comm')              # as ps and top say, once it is set
    deadline = time.monotonic() + 10.0
    while comm.read_text() != 'robot_7\n' and time.monotonic() < deadline:
        time.sleep(0.01)
    assert comm.read_text() == 'robot_7\n'
    os.kill(server.process.pid, signal.SIGINT)           # a Ctrl-C reaches the whole group
    time.sleep(0.3)
    assert server.process.poll() is None and child.poll() is None
    server.close()                                       # end of its stdin
    assert server.process.returncode == 0
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and Path(f'/proc/{child.pid}').exists():
        time.sleep(0.05)
    assert not Path(f'/proc/{child.pid}').exists()       # SIGTERM by the parent-death signal


def test_children_of_a_server_that_died_end_and_say_so(server, tmp_path):
    child = server.spawn('fork_child', ['sleep', '60'], child_env('x'), str(tmp_path / 'c'))
    server.process.kill()                               # not closed: killed
    assert child.wait(timeout=10) == -signal.SIGTERM    # its parent-death signal
    with pytest.raises(RuntimeError, match='could not start'):
        server.spawn('fork_child', ['0'], child_env('x'), str(tmp_path / 'd'))
