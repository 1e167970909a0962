"""The runner's own node: sim time, MSE (from the agents' status) and collisions (from the
simulator's status) for the progress line, and every robot's answer to the last tick.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from coverage_agents.messages.auth import TeamKey, Verifier
from coverage_agents.messages.inbox import Inbox
from coverage_agents.messages.wire import StatusFields, decode_status
from coverage_sim.world.scenario import Scenario

#: Wall seconds between two redraws of the progress line.
PROGRESS_PERIOD = 0.5


class ProgressWatcher:
    """A small node of the runner's own: sim time, MSE (from the agents' status) and
    collisions (from the simulator's status) for the progress line.
    """

    def __init__(self, env: dict[str, str], scenario: Scenario, show: bool = True,
                 key: TeamKey | None = None) -> None:
        for name in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                     'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
                     'ROS_DISCOVERY_SERVER', 'ROS_SUPER_CLIENT'):
            if name in env:
                os.environ[name] = env[name]
            else:
                os.environ.pop(name, None)
        import rclpy
        from coverage_msgs.msg import CoverageStatus, SimStatus
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor

        from coverage_agents.nodes.ros_common import (
            SIM_STATUS_TOPIC,
            STATUS_TOPIC,
            STREAM_LATCHED,
        )
        from coverage_sim.world.sim_status import status_dict
        self.rclpy = rclpy
        self.context = Context()
        from rclpy.signals import SignalHandlerOptions
        # No rclpy signal handlers in the runner: with them, its SIGINT only shut this context
        # down and the run went on; Python's own handler raises KeyboardInterrupt, and the
        # runner stops every process cleanly (execute).
        rclpy.init(context=self.context, args=[], signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('coverage_runner', context=self.context,
                                      start_parameter_services=False)
        # The agents' status comes N times a tick: rclpy message objects and the
        # SingleThreadedExecutor cost the runner 21 ms of CPU a tick at N = 100, as much as the
        # recorder. Raw bytes with the three fields read (coverage_agents.messages.wire) and the
        # EventsExecutor, as the nodes have. (Reading only some of them is no way out: a
        # reliable reader left untaken kept the samples of one agent process and refused the
        # other's.)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.duration = scenario.duration
        self.errors: dict[int, float] = {}
        self.answered: dict[int, int] = {}     # robot -> newest tick its status describes
        self.sim: dict[str, Any] = {}
        # Transient local, as the agents' status writers: the answers to the last tick reach
        # this reader even when a writer matches it only after the run (a fast lockstep run).
        self.node.create_subscription(CoverageStatus, STATUS_TOPIC, self.on_status,
                                      STREAM_LATCHED, raw=True)
        self.node.create_subscription(SimStatus, SIM_STATUS_TOPIC,
                                      lambda m: self.sim.update(status_dict(m)),
                                      STREAM_LATCHED)
        self.last_print = 0.0
        self.show = show
        self.spinning = False      # inside the executor's spin_once (spin)
        self.interrupted = False   # a stop signal came during it
        # Read at each redraw and while the answers to the last tick are awaited.
        verifier = Verifier(key) if key is not None else None
        self.inbox: Inbox[StatusFields] = Inbox(
            decode_status, verifier.status if verifier is not None else None,
            'coverage status', team=scenario.n_robots)

    def on_status(self, data: bytes) -> None:
        """Keep a robot's status as received (:class:`Inbox`: the agents send N a
        tick, the progress line needs each robot's newest a few times a second).
        """
        self.inbox.add(data)

    def read_statuses(self) -> None:
        """Take each robot's newest status that decodes and, with the team's key, verifies:
        its position error and tick (one that fails is skipped: the recorder keeps it and
        the analysis counts it).
        """
        for status in self.inbox.take()[0]:
            self.errors[status.robot_id] = status.position_error
            self.answered[status.robot_id] = max(status.tick,
                                                 self.answered.get(status.robot_id, -1))

    def spin(self, seconds: float) -> None:
        """One spin of the executor (at most ``seconds``). A SIGINT or SIGTERM that comes
        meanwhile is raised as KeyboardInterrupt once the spin has returned (``interrupt``),
        never inside the executor: raised there, in a callback's call, it came out of
        spin_once as a RuntimeError ('Unable to convert call argument') and the runner ended
        with 1 instead of stopping the run.
        """
        self.spinning = True
        try:
            self.executor.spin_once(timeout_sec=seconds)
        finally:
            self.spinning = False
        if self.interrupted:
            self.interrupted = False
            raise KeyboardInterrupt

    def interrupt(self) -> bool:
        """A signal to stop came (from the runner's handler): True when it is raised after the
        current spin (:meth:`spin`), False when no spin is going on (raise it at once).
        """
        if self.spinning:
            self.interrupted = True
        return self.spinning

    def wait_for_answers(self, tick: int, robots: set[int], timeout: float) -> set[int]:
        """Spin until every robot of ``robots`` has reported ``tick`` (or ``timeout`` wall
        seconds passed); the robots that did not (empty when they all did).
        """
        deadline = time.monotonic() + timeout
        while True:
            self.read_statuses()
            silent = {i for i in robots if self.answered.get(i, -1) < tick}
            if not silent or time.monotonic() >= deadline:
                return silent
            self.spin(0.05)

    def poll(self, seconds: float) -> None:
        """Spin for ``seconds`` and redraw the progress line (at most every
        PROGRESS_PERIOD).
        """
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.spin(max(0.0, deadline - time.monotonic()))
        self.draw()

    def draw(self, last: bool = False) -> None:
        """Redraw the progress line: at most every PROGRESS_PERIOD, or now when ``last``."""
        if not self.show or not self.sim or (
                not last and time.monotonic() - self.last_print < PROGRESS_PERIOD):
            return
        self.last_print = time.monotonic()
        self.read_statuses()
        t = float(self.sim.get('t', 0.0))
        frac = min(1.0, t / self.duration) if self.duration > 0 else 0.0
        bar = '#' * int(30 * frac) + '-' * (30 - int(30 * frac))
        mse = (sum(e * e for e in self.errors.values()) / len(self.errors)
               if self.errors else float('nan'))
        line = (f'\r[{bar}] t={t:6.2f}/{self.duration:.1f} s  MSE={mse:.3e} m^2  '
                f'collisions={self.sim.get("collisions", 0)}  '
                f'dropped={self.sim.get("dropped", [])}')
        stream = sys.stdout
        stream.write(line if stream.isatty() else line.lstrip('\r') + '\n')
        stream.flush()

    def close(self) -> None:
        """Destroy the node and its context."""
        if self.show and sys.stdout.isatty():
            print()
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)
