"""What an agent knows of the other robots, free of ROS: the newest accepted state of each
robot, and the positions of suspect robots kept as obstacles.

A robot is suspect when correctly signed states of its id come from two places at once (a
motion faster than it can move: :func:`~coverage_agents.core.validation.motion_problem`), or
when it says itself that another process signs states with its id (a leaked key, or two
processes with one id). Its team does not trust whichever state came last: the state that
would have it jump is refused as its state but kept as an obstacle (a *phantom*, under an id
of its own, PHANTOM_BASE * (k + 1) + robot id, ``RobotState.obstacle``), so every robot
keeps clear of both positions; the cells are computed without the phantom (nothing is known
to cover from there). With no suspect robot the table is what it always was: the newest
state of each robot by stamp.
"""

from __future__ import annotations

import math

from coverage_agents.core.state import RobotState
from coverage_agents.core.validation import MOTION_SLACK, motion_problem
from coverage_agents.messages.ros_math import tick_of

#: Phantom ids start above every robot id (a uint32).
PHANTOM_BASE = 2**32
#: Phantoms kept per suspect robot (the newest ones, by the track they continue).
PHANTOMS_PER_ROBOT = 2
#: Sim seconds a robot stays suspect after the last evidence against it.
SUSPECT_MEMORY = 5.0
#: How far [control periods] a state's stamp may lead the newest odometry in the speed
#: check: a state stamped ahead buys no time to move in.
LEAD_PERIODS = 2.0

#: The kinds of rejection :meth:`NeighbourTable.admit` reports (as an agent counts them).
IMPLAUSIBLE = 'implausible'
OLDER = 'input'


class NeighbourTable:
    """The newest kept state of each robot, its control tick, the phantoms of suspect robots,
    and the newest odometry stamp of the agents using the table (one agent, or all of a
    container's, which share one table), against which states from the future are told.
    ``speed_limit`` [m/s] is the fastest a robot of the team moves, ``slack`` [m] what two of
    its states may differ by beyond it (:func:`~coverage_agents.core.validation.motion_slack`).
    """

    def __init__(self, control_rate: float, staleness: float,
                 speed_limit: float = math.inf, slack: float = MOTION_SLACK) -> None:
        self.states: dict[int, RobotState] = {}
        self.ticks: dict[int, int] = {}
        self.rate = control_rate
        self.horizon = 10.0 * staleness   # [s] ahead of the newest odometry: the future
        self.newest_odometry = -math.inf
        self.speed_limit = speed_limit
        self.slack = slack
        self.phantoms: dict[int, RobotState] = {}
        self.evidence: dict[int, float] = {}   # suspect robot -> stamp of the latest evidence
        self._snapshot: list[RobotState] | None = None

    def from_future(self, stamp: float) -> bool:
        """True when a state stamped ``stamp`` lies further ahead of the newest odometry than
        any clock skew explains (never before the first odometry).
        """
        return stamp > self.newest_odometry + self.horizon and self.newest_odometry > -math.inf

    def keep(self, state: RobotState, force: bool = False) -> int | None:
        """Keep ``state`` unless a newer one of its robot is known (``force``: keep it even
        so); its control tick, or None when it was older.
        """
        known = self.states.get(state.robot_id)
        if known is not None and state.stamp < known.stamp and not force:
            return None
        tick = tick_of(state.stamp, self.rate)
        self.states[state.robot_id] = state
        self.ticks[state.robot_id] = tick
        self._snapshot = None
        return tick

    def implausible(self, state: RobotState) -> str | None:
        """What is impossible about ``state`` given the kept state of its robot (a move
        faster than the speed limit), or None. A stamp ahead of the newest odometry counts
        as at most LEAD_PERIODS periods ahead.
        """
        known = self.states.get(state.robot_id)
        if known is None or self.speed_limit == math.inf:
            return None
        stamp = state.stamp
        if self.newest_odometry > -math.inf:
            stamp = min(stamp, self.newest_odometry + LEAD_PERIODS / self.rate)
        return motion_problem(known.x, known.y, known.stamp, state.x, state.y, stamp,
                              self.speed_limit, self.slack)

    def admit(self, state: RobotState, replayed: bool = False) -> tuple[int | None, str, str]:
        """Take a verified state of another robot: (its tick, '', '') when it is kept as that
        robot's state (of a suspect robot, the state it replaces stays a phantom when the two
        are more than MOTION_SLACK apart), else (None, why, kind): ``kind`` IMPLAUSIBLE for a
        state that would have its robot jump (kept as a phantom, its robot now suspect),
        OLDER for one older than the state known. ``replayed``: an authentic state not newer
        than the last one accepted of its robot; of a suspect robot it is kept as a phantom
        (a second signer ahead of the first makes the other's states look replayed), else
        refused (kind '').
        """
        robot_id = state.robot_id
        if replayed:
            if self.suspect(robot_id):
                self.keep_phantom(state)
                return None, f'replayed state of suspect robot {robot_id} kept as an obstacle', ''
            return None, f'replayed agent state of robot {robot_id}', ''
        problem = self.implausible(state)
        if problem is not None:
            self.keep_phantom(state)
            self.mark_suspect(robot_id, state.stamp)
            return (None, f'agent state of robot {robot_id}: {problem} (kept as an obstacle; '
                          f'robot {robot_id} is suspect)', IMPLAUSIBLE)
        known = self.states.get(robot_id)
        tick = self.keep(state)
        if tick is None:
            return None, f'agent state of robot {robot_id} older than the one known', OLDER
        if known is not None and self.suspect(robot_id) and \
                math.hypot(state.x - known.x, state.y - known.y) > self.slack:
            # Of a suspect robot, two signers may alternate within the speed bound: the
            # position the new state replaces stays an obstacle too.
            self.keep_phantom(known)
        return tick, '', ''

    def mark_suspect(self, robot_id: int, stamp: float) -> None:
        """Robot ``robot_id`` is suspect (evidence stamped ``stamp``)."""
        self.evidence[robot_id] = max(stamp, self.evidence.get(robot_id, -math.inf))

    def suspect(self, robot_id: int) -> bool:
        """True while robot ``robot_id`` is suspect (SUSPECT_MEMORY)."""
        seen = self.evidence.get(robot_id)
        return seen is not None and seen + SUSPECT_MEMORY >= self.newest_odometry

    def suspects(self) -> list[int]:
        """The suspect robots, sorted."""
        return sorted(i for i in self.evidence if self.suspect(i))

    def keep_phantom(self, state: RobotState) -> None:
        """Keep ``state`` as an obstacle: it continues the phantom of its robot it is
        plausible with (if newer), else takes a free slot or the oldest one.
        """
        robot_id = state.robot_id
        slots = [PHANTOM_BASE * (k + 1) + robot_id for k in range(PHANTOMS_PER_ROBOT)]
        track = next((s for s in slots if s in self.phantoms and motion_problem(
            self.phantoms[s].x, self.phantoms[s].y, self.phantoms[s].stamp, state.x, state.y,
            state.stamp, self.speed_limit, self.slack) is None), None)
        if track is not None and self.phantoms[track].stamp > state.stamp:
            return
        if track is None:
            track = next((s for s in slots if s not in self.phantoms), None)
        if track is None:
            track = min(slots, key=lambda s: self.phantoms[s].stamp)
        self.phantoms[track] = RobotState(track, state.x, state.y, state.theta, state.v,
                                          state.w, state.radius, state.stamp, obstacle=True)
        self._snapshot = None

    def snapshot(self) -> list[RobotState]:
        """The kept states (then the phantoms) as a list: the same list until the next
        change, so the agents of a container that step on it together share its checks
        (:func:`step_together`). Phantoms older than the staleness bound are left out by the
        step itself.
        """
        if self._snapshot is None:
            self._snapshot = list(self.states.values())
            if self.phantoms:
                self._snapshot += self.phantoms.values()
        return self._snapshot
