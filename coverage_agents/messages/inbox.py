"""What a display reads of the agents' messages: kept as received, decoded and verified only
when read. No rclpy: mypy strict, unit-tested without a ROS graph.

The agents send N coverage_msgs/AgentState and N CoverageStatus a tick; the runner's progress
line and the visualizer use each robot's newest a few times a second. Decoding every message
in full and checking its tag as it was received cost those two roles a fifth more CPU per
tick with authentication than without. An :class:`Inbox` keeps the bytes per robot (only the
robot id is read on arrival) and, when read, decodes and verifies each robot's newest first,
down to the first that passes: what is used was checked as before; what was passed over was
superseded, and is neither decoded nor checked.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, Protocol, TypeVar

from coverage_agents.messages.wire import robot_id_of

#: Messages kept per robot until they are read: a flood of forged ones can hide a robot's
#: newest while it lasts, never grow the memory.
PER_ROBOT = 8
#: Robots an inbox without a known team keeps messages of (a flood of invented ids cannot
#: grow it either).
MAX_ROBOTS = 4096


class _OfRobot(Protocol):
    @property
    def robot_id(self) -> int: ...


_M = TypeVar('_M', bound=_OfRobot)


class Inbox(Generic[_M]):
    """Each robot's messages of one topic as received, read newest first (:meth:`take`).

    ``decode`` gives the fields of a message's bytes (None: malformed), ``check`` why to refuse
    decoded fields and the bytes they came from (None: take them; with the team's key,
    :meth:`Verifier.state` or :meth:`Verifier.status`), or is None to take every well-formed
    one. ``what`` names the message in a refusal ('agent state'). ``team``: the number of
    robots (ids 0 .. team - 1; a message of another id is dropped on arrival), or 0 when
    unknown.
    """

    def __init__(self, decode: Callable[[bytes], _M | None],
                 check: Callable[[_M, bytes], str | None] | None, what: str, team: int = 0,
                 per_robot: int = PER_ROBOT) -> None:
        self.decode = decode
        self.check = check
        self.what = what
        self.team = team
        self.per_robot = per_robot
        self.kept: dict[int, list[bytes]] = {}

    def add(self, data: bytes) -> str | None:
        """Keep a message as received (None); or why it was dropped at once: no robot id can
        be read ('malformed agent state (N bytes)'), one outside the team, too many robots.
        """
        robot = robot_id_of(data)
        if robot is None:
            return f'malformed {self.what} ({len(data)} bytes)'
        if self.team > 0 and not 0 <= robot < self.team:
            return f'{self.what} of robot {robot}, outside the team of {self.team}'
        kept = self.kept.get(robot)
        if kept is None:
            if len(self.kept) >= MAX_ROBOTS:
                return f'{self.what} of robot {robot}: more than {MAX_ROBOTS} robots'
            kept = self.kept[robot] = []
        kept.append(data)
        if len(kept) > self.per_robot:
            del kept[0]
        return None

    def take(self) -> tuple[list[_M], list[str]]:
        """Per robot with messages kept, the newest that decodes and passes ``check``, and
        why each one tried before it was refused ('malformed agent state (N bytes)', or
        'agent state of robot I: <reason>'); the inbox is empty afterwards.
        """
        taken: list[_M] = []
        refused: list[str] = []
        for robot, kept in self.kept.items():
            for data in reversed(kept):
                fields = self.decode(data)
                if fields is None or fields.robot_id != robot:
                    refused.append(f'malformed {self.what} ({len(data)} bytes)')
                    continue
                reason = self.check(fields, data) if self.check is not None else None
                if reason is not None:
                    refused.append(f'{self.what} of robot {robot}: {reason}')
                    continue
                taken.append(fields)
                break
        self.kept.clear()
        return taken, refused
