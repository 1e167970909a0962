"""The simulator's part of a run's changing density: it publishes the scenario's density
program (``density_schedule``, moving components) on /coverage/density ahead of time.

Each update goes out ``LEAD`` seconds (sim time) before its stamp, at most one per tick (the
topic's writer keeps only the newest, depth 1). In lockstep the simulator then waits, before
it publishes the next odometry, until every matched reader has acknowledged it: an agent has
it before the tick it takes effect at, so lockstep runs stay deterministic and equal to the
reference engine, which applies the same program. The readers (every agent process and the
recorder) are matched before tick 0 (:meth:`DensityFeed.connected`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node

from coverage_agents.core.density_schedule import DensityUpdate
from coverage_agents.messages.auth import Signer
from coverage_agents.nodes.density_intake import density_message
from coverage_agents.nodes.ros_common import DENSITY_QOS, DENSITY_TOPIC

#: Sim seconds an update is published before its stamp.
LEAD = 1.0


class DensityFeed:
    """Publishes ``program`` from ``node`` (nothing, and no endpoint, for an empty one),
    each density signed by ``signer`` (the operator's signature: the simulator runs the
    scenario's program); ``wait`` [s wall]: in lockstep, how long to wait for the readers'
    acknowledgements.
    """

    def __init__(self, node: Node, program: Sequence[DensityUpdate], lockstep: bool,
                 wait: float, signer: Signer) -> None:
        self.node = node
        self.signer = signer
        self.program = list(program)
        self.lockstep = lockstep
        self.wait = wait
        self.next = 0
        self.pub: Any = node.create_publisher(type(density_message(self.program[0])),
                                              DENSITY_TOPIC, DENSITY_QOS) \
            if self.program else None

    def connected(self, readers: int) -> bool:
        """True when there is nothing to publish, or ``readers`` readers are matched."""
        return self.pub is None or self.pub.get_subscription_count() >= readers

    def before_tick(self, t: float) -> None:
        """Before the odometry of the tick at ``t`` [s]: publish the next update if its time
        to go out has come (in lockstep, and wait until the readers have it).
        """
        if self.pub is None or self.next >= len(self.program):
            return
        update = self.program[self.next]
        if update.stamp - LEAD > t + 1e-9:
            return
        if not self.lockstep and self.next > 0 and \
                not self.pub.wait_for_all_acked(Duration(nanoseconds=0)):
            return   # real time: the one before is still on its way
        self.pub.publish(self.signer.density(density_message(update)))
        self.next += 1
        log = self.node.get_logger()
        log.info(f't = {t:.2f} s: density of stamp {update.stamp:.3f} s published')
        if self.lockstep and not self.pub.wait_for_all_acked(
                Duration(nanoseconds=int(self.wait * 1e9))):
            log.warning(f'the density of stamp {update.stamp:.3f} s was not acknowledged by '
                        f'every reader within {self.wait} s; a lockstep run may differ from '
                        f'the reference')
