"""Helpers for tests that start real ROS 2 processes: private domains, PIDs, deadlines."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_counter = itertools.count()


def private_domain() -> int:
    """A ROS_DOMAIN_ID for one test, distinct within this pytest process: from 110..229, or
    from the range ``COVERAGE_TEST_DOMAINS`` (``LO-HI``) names, so that suites running side
    by side on one machine (two checkouts) never share a domain.
    """
    from coverage_sim.tools.shm import clean_zombie_ports
    lo, hi = (int(v) for v in os.environ.get('COVERAGE_TEST_DOMAINS', '110-229').split('-'))
    # pytest-xdist workers (gw0, gw1, ...) split the range: two tests running at once never
    # share a domain.
    worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    workers = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    if worker.startswith('gw') and workers > 1:
        share = (hi - lo + 1) // workers
        lo = lo + int(worker[2:]) * share
        hi = lo + share - 1
    domain = lo + (os.getpid() * 7 + next(_counter)) % (hi - lo + 1)
    clean_zombie_ports(domain)   # a killed process of an earlier test may have left ports
    return domain


def one_host(env) -> None:
    """Localhost discovery in ``env`` as a run has it: UDP on 127.0.0.1, no shared memory
    (coverage_sim.tools.run_setup.one_host_graph).
    """
    from coverage_sim.tools.run_setup import one_host_graph
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    one_host_graph(env)


def ros_env(domain: int) -> dict[str, str]:
    """The environment of a test's processes: its own domain, localhost discovery."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    one_host(env)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def executable(name: str) -> Path:
    """The installed console script lib/nonholonomic_coverage/<name>."""
    return ROOT / 'install' / 'nonholonomic_coverage' / 'lib' / 'nonholonomic_coverage' / name


#: The parameters of a node started by a test of something else than authentication (a node
#: without a key refuses to start unless it is asked to run without: docs/security.md).
NO_AUTH = ('-p', 'authentication:=off')


def start_node(name: str, log: Path, domain: int, *ros_args: str) -> subprocess.Popen:
    """The installed node ``name`` started with ``--ros-args *ros_args`` in ``domain``, its
    stdout and stderr into ``log``.
    """
    with open(log, 'wb') as sink:
        return subprocess.Popen([str(executable(name)), '--ros-args', *ros_args], stdout=sink,
                                stderr=subprocess.STDOUT, env=ros_env(domain))


def coverage(args: list[str], domain: int, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """Run the ``coverage`` CLI to completion in its own domain."""
    return subprocess.run([str(executable('coverage')), *args], env=ros_env(domain),
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def log_tails(out: Path, lines: int = 25) -> str:
    """The last ``lines`` lines of every log of the run in ``out`` (for a failed assertion:
    CI shows the message, not the run directory).
    """
    parts = []
    for log in sorted((out / 'logs').glob('*.log')):
        tail = log.read_text(errors='replace').splitlines()[-lines:]
        parts.append(f'--- {log.name} (last {len(tail)} lines)\n' + '\n'.join(tail))
    return '\n'.join(parts)


def coverage_run(tmp_path: Path, name: str, scenario: str, *args: str,
                 progress: bool = False) -> tuple[Path, dict]:
    """``coverage run SCENARIO --out tmp_path/name ARGS`` that must succeed; its output
    directory and summary. ``progress``: with its progress lines, kept in stdout.txt of the
    output directory.
    """
    out = tmp_path / name
    res = coverage(['run', scenario, '--out', str(out), *([] if progress else ['--no-progress']),
                    *args], private_domain())
    assert res.returncode == 0, res.stdout + res.stderr + log_tails(out)
    if progress:
        (out / 'stdout.txt').write_text(res.stdout)
    return out, json.loads((out / 'summary.json').read_text())


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT a process we started (by its PID), SIGKILL it if it does not exit in time."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def wait_for_line(path: Path, text: str, timeout: float = 30.0) -> bool:
    """True once ``text`` appears in the file at ``path``, False at the deadline."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors='replace'):
            return True
        time.sleep(0.1)
    return False


PYTHON = sys.executable


def scenario_only_bag(bag: Path, scenario_raw: dict) -> Path:
    """Write a rosbag2 (MCAP) at ``bag`` holding only the scenario on /coverage/scenario."""
    import yaml
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/coverage/scenario', 'std_msgs/msg/String',
                                     typestore=store)
        msg = store.types['std_msgs/msg/String'](data=yaml.safe_dump(scenario_raw))
        writer.write(conn, 1, store.serialize_cdr(msg, 'std_msgs/msg/String'))
    return bag


class GraphNode:
    """A test's own node on ``domain`` (localhost discovery), in a private rclpy Context
    with its own executor, as rclpy's tests do. A context manager; :meth:`close` ends it.
    """

    def __init__(self, domain: int, name: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        # The participant takes its discovery from the environment when it is created; the
        # test process's own environment is left as it was (the runs a test starts read it).
        names = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')
        before = {k: os.environ.get(k) for k in names}
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        one_host(os.environ)
        try:
            self.ctx = Context()
            rclpy.init(context=self.ctx, domain_id=domain)
            self.node = rclpy.create_node(name, context=self.ctx)
        finally:
            for k, v in before.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def __enter__(self) -> GraphNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def spin(self, seconds: float) -> None:
        """Spin for ``seconds`` of wall time."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def _own(self, infos) -> int:
        me = (self.node.get_name(), self.node.get_namespace())
        return sum(1 for i in infos if (i.node_name, i.node_namespace) == me)

    def matched_readers(self, writer) -> int:
        """How many readers of other nodes ``writer`` is matched to. rclpy's
        ``get_subscription_count`` counts this node's own readers of the topic too, so a
        test node that also listens on the topic it writes sees a match before any other
        node exists.
        """
        own = self._own(self.node.get_subscriptions_info_by_topic(writer.topic_name))
        return writer.get_subscription_count() - own

    def matched_writers(self, reader) -> int:
        """How many writers of other nodes ``reader`` is matched to (see
        :meth:`matched_readers`).
        """
        own = self._own(self.node.get_publishers_info_by_topic(reader.topic_name))
        return reader.get_publisher_count() - own

    def others(self, topic: str, readers: bool = True) -> int:
        """How many readers (or writers) of ``topic`` other nodes have in the graph."""
        infos = (self.node.get_subscriptions_info_by_topic if readers else
                 self.node.get_publishers_info_by_topic)(topic)
        return len(infos) - self._own(infos)

    def wait_for(self, predicate, timeout: float = 20.0) -> bool:
        """Spin until ``predicate()`` holds (True) or ``timeout`` wall seconds pass."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return bool(predicate())
