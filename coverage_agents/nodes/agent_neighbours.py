"""An agent's intake of the states on /coverage/agent_states: checked, its own echoes told
apart from impostors, faults injected, kept in the neighbour table.

:class:`NeighbourIntake` is a part of :class:`~coverage_agents.nodes.agent_node.CoverageAgent`
(a mixin of the node). :func:`verify_state` and :func:`neighbour_state` are what every
receiver of a state does with it, the agent container too. A kept state that completes the
pending tick starts its step (:meth:`Stepper.heard`, :mod:`coverage_agents.nodes.agent_step`).

The states are read in batches: on arrival a state is only kept as received, its robot and
stamp peeked (:func:`~coverage_agents.messages.wire.peek_state`); all the unread ones are
decoded, checked and kept (:meth:`NeighbourIntake.read_states`) when the peeked ones cover
every robot the pending step awaits, when the robot's own measurement starts a tick, before
any step, and when UNREAD_LIMIT are waiting. Each state is checked as before, in the order it
came, and every refusal counted; a step sees the same table. What changes is that the 19
states of a tick at N = 20 are decoded and checked back to back rather than each in a callback
of its own, whose caches the rest of the process keeps cold (side by side in lockstep at
N = 20: 5-7 % less CPU per tick for the agents).
"""

from __future__ import annotations

import collections
import itertools
import math
import random
import time
from collections.abc import Sequence

from coverage_agents.core.neighbours import SUSPECT_MEMORY, NeighbourTable
from coverage_agents.core.state import RobotState
from coverage_agents.core.validation import received_state_problem
from coverage_agents.messages.auth import REPLAYED, STATE, Verifier
from coverage_agents.messages.ros_math import tick_of
from coverage_agents.messages.wire import StateFields, decode_agent_state, peek_state
from coverage_agents.nodes.rejections import AUTH

#: How many of its own published states an agent remembers to recognise their echoes.
OWN_ECHO_TICKS = 200
#: States kept unread at most (a flood, or a robot without a step pending for long): at that
#: many they are read, so the memory stays bounded and nothing is dropped unread.
UNREAD_LIMIT = 1024


def verify_state(verifier: Verifier | None, msg: StateFields, now_us: int | None = None,
                 data: bytes | None = None) -> tuple[str | None, bool]:
    """(why to reject it, or None; whether it is a replay) of a received state, by its tag
    (without authentication: nothing to reject) at the receiver's clock ``now_us`` (default
    now); ``data``: the bytes ``msg`` was decoded from (:meth:`Verifier.state`). A replay, an
    authentic state not newer than the last one accepted of its robot, is not rejected here:
    of a suspect robot, or with this robot's own id, it tells something
    (:meth:`NeighbourTable.admit`).
    """
    if verifier is None:
        return None, False
    return _verdict(msg, verifier.state(msg, data, now_us))


def verify_states(verifier: Verifier, batch: Sequence[tuple[StateFields, bytes]],
                  now_us: int | None = None) -> list[tuple[str | None, bool]]:
    """:func:`verify_state` of every (decoded state, its bytes) of ``batch``, in order, in one
    :meth:`Verifier.states`.
    """
    return [_verdict(m, reason)
            for (m, _), reason in zip(batch, verifier.states(batch, now_us))]


def _verdict(msg: StateFields, reason: str | None) -> tuple[str | None, bool]:
    """:func:`verify_state`'s answer for the verifier's ``reason`` about ``msg``."""
    if reason is None:
        return None, False
    if reason == REPLAYED:
        return None, True
    return f'agent state of robot {msg.robot_id}: {reason}', False


def neighbour_state(msg: StateFields) -> RobotState:
    """The RobotState of a received (and checked) AgentState."""
    return RobotState(msg.robot_id, msg.x, msg.y, msg.theta, msg.v, msg.w, msg.radius, msg.stamp)


class NeighbourIntake:
    """The neighbour states of an agent (a mixin of the node; see the module docstring)."""

    def init_neighbours(self, fault_seed: int) -> None:
        """Set up the intake (after :meth:`AgentSetup.read_parameters`): an empty table,
        nothing delayed, dropped or impersonated, the drops seeded by ``fault_seed`` and the
        robot id.
        """
        self.rng = random.Random(fault_seed * 1_000_003 + self.robot_id)
        self.delayed: collections.deque[tuple[float, RobotState, bool]] = collections.deque()
        self.dropped_states = 0
        # The container replaces it with the table all its agents share.
        self.table = NeighbourTable(self.config.control_rate, self.config.staleness,
                                    self.config.speed_limit, self.config.motion_slack)
        # The states this agent published, by stamp: its own echoes, whenever they arrive,
        # are not another robot claiming its id (bounded: the last OWN_ECHO_TICKS ticks).
        self.own_published: collections.OrderedDict[float, tuple[float, float]] = \
            collections.OrderedDict()
        # The same states as sent (bytes): an echo equal to one of them is this agent's own,
        # passed over before it is decoded or checked (read_states).
        self.own_sent: collections.OrderedDict[bytes, None] = collections.OrderedDict()
        self.impersonations = 0
        self.impersonated_at = -math.inf   # stamp of the newest state impersonating this robot
        self.unread: list[bytes] = []   # states as received, in their order (read_states)
        # Awaited robots with an unread state of the pending tick: emptied with the unread
        # states (read_states), before any new tick is pended (take_measurement reads first).
        self.peeked: set[int] = set()
        self.reading = False            # read_states is running: no step in between

    def on_state_data(self, data: bytes) -> None:
        """A neighbour's state as received (serialized): kept unread, and all the unread ones
        read (:meth:`read_states`) when they are UNREAD_LIMIT, or when the peeked robot and
        stamp of this one complete the robots the pending step awaits; then the step, if the
        states read did complete them.
        """
        unread = self.unread
        unread.append(data)
        awaiting = self.awaiting
        if len(unread) < UNREAD_LIMIT:
            if not awaiting or self.pending is None:
                return None
            peek = peek_state(data)
            if peek is None or peek[0] not in awaiting or \
                    tick_of(peek[1], self.config.control_rate) < self.pending[1]:
                return None
            self.peeked.add(peek[0])
            if len(self.peeked) < len(awaiting):
                return None
        self.read_states()
        if self.pending is not None and self.awaiting is not None and not self.awaiting:
            self.try_step()
        return None

    def read_states(self) -> None:
        """Decode, check (all in one :func:`verify_states`) and keep (:meth:`keep_state`)
        every unread state, in the order they came; none starts a step meanwhile (the caller
        steps when it is due).
        """
        if not self.unread:
            return
        unread, self.unread = self.unread, []
        self.peeked.clear()
        self.reading = True
        own_sent = self.own_sent
        # the receiver's clock for the whole batch (the verifier's: the wall clock)
        now_us = self.verifier.clock() if self.verifier is not None else None
        try:
            batch = [(decode_agent_state(data), data) for data in unread
                     if data not in own_sent]
            # one verdict per decoded state, in order (without authentication: nothing wrong)
            verdicts = iter(verify_states(self.verifier, [
                (msg, data) for msg, data in batch if msg is not None], now_us)) \
                if self.verifier is not None else itertools.repeat((None, False))
            for msg, _ in batch:       # in the order they came (each verdict in its turn)
                if msg is None:
                    self.reject('malformed agent state', 'malformed')
                else:
                    self.keep_state(msg, next(verdicts))
        finally:
            self.reading = False

    def on_state(self, msg: StateFields | None, now_us: int | None = None,
                 data: bytes | None = None) -> None:
        """A neighbour's state (decoded by :func:`decode_agent_state` from ``data``; None: the
        bytes were not an AgentState): keep the newest valid one per robot. The checks every
        receiver makes are :func:`verify_state` (with authentication, first; ``now_us`` the
        receiver's clock, default now) and :func:`received_state_problem`; then this robot's
        own (its id, its clock), the fault injection, and :meth:`accept`.
        """
        if msg is None:
            return self.reject('malformed agent state', 'malformed')
        return self.keep_state(msg, verify_state(self.verifier, msg, now_us, data))

    def keep_state(self, msg: StateFields, verdict: tuple[str | None, bool]) -> None:
        """The rest of :meth:`on_state` once ``msg`` was verified (``verdict``: what
        :func:`verify_state` said of it).
        """
        forged, replayed = verdict
        if forged is not None:
            return self.reject(forged, AUTH)
        problem = received_state_problem(msg, self.config.frame_id, self.config.bounds,
                                         self.team_max)
        if problem:
            return self.reject(*problem)
        if msg.robot_id == self.robot_id:
            self.own_state(neighbour_state(msg), replayed)
            return None
        if msg.impersonated and not replayed:
            self.table.mark_suspect(msg.robot_id, msg.stamp)
        if self.table.from_future(msg.stamp):
            return self.reject(f'agent state of robot {msg.robot_id} from the future '
                               f'({msg.stamp:.3f} s)')
        state = neighbour_state(msg)
        if self.drop_probability > 0.0 and self.rng.random() < self.drop_probability:
            self.dropped_states += 1
            return None
        if self.delay > 0.0:
            self.delayed.append((time.monotonic() + self.delay, state, replayed))
            return None
        self.accept(state, replayed)
        return None

    def remember_own(self, stamp: float, own: RobotState, sent: bytes = b'',
                     sequence: int = 0) -> None:
        """Remember a state this agent broadcast (its stamp, its position; ``sent`` the bytes
        it sent, signed with ``sequence``): its echo is not an impostor (:meth:`own_state`),
        and an echo equal to ``sent`` is passed over unread (:meth:`read_states`; the verifier
        takes ``sequence`` as the last accepted of this robot, so a replay of an older one is
        still REPLAYED). The last OWN_ECHO_TICKS are kept.
        """
        self.own_published[stamp] = (own.x, own.y)
        while len(self.own_published) > OWN_ECHO_TICKS:
            self.own_published.popitem(last=False)
        if sent:
            self.own_sent[sent] = None
            while len(self.own_sent) > OWN_ECHO_TICKS:
                self.own_sent.popitem(last=False)
            if self.verifier is not None and sequence:
                self.verifier.sent(STATE, self.robot_id, sequence)

    def own_state(self, state: RobotState, replayed: bool = False) -> bool | None:
        """A valid state with this robot's id: its own echo (True, whenever it arrives), or
        one from before this process's first odometry (False: an earlier life of the robot),
        or else another process claiming its id (None), which is reported: with
        authentication (it was correctly signed) an impersonation, counted in the status, its
        position kept as an obstacle (unless it lies within this robot's own disk) and this
        robot's states saying it is impersonated; without, a duplicate robot id. Never a
        neighbour.
        """
        if self.own_published.get(state.stamp) == (state.x, state.y):
            return True
        if replayed:
            self.reject(f"replayed agent state with this robot's id {self.robot_id}", AUTH)
            return None
        if self.first_odom_stamp is None or state.stamp < self.first_odom_stamp:
            return False
        if self.verifier is None:
            self.reject(f"a state from another robot claiming this robot's id "
                        f'{self.robot_id} (duplicate robot id)', 'duplicate')
            return None
        self.impersonations += 1
        self.impersonated_at = max(self.impersonated_at, state.stamp)
        # An impostor within this robot's own disk is no robot (two disks cannot be there):
        # nothing to keep clear of. Beyond, it may be a second robot run with this id.
        own = self.own
        if own is None or math.hypot(state.x - own.x, state.y - own.y) > \
                own.radius + state.radius:
            self.table.keep_phantom(state)
        self.table.mark_suspect(self.robot_id, state.stamp)
        self.reject(f"a correctly signed state with this robot's id {self.robot_id} that it "
                    f'did not send, at ({state.x:.3f}, {state.y:.3f}) m: its key leaked or a '
                    f'second process runs with its id; kept as an obstacle, and this robot '
                    f'says it is impersonated', 'impersonation')
        return None

    def impersonated(self) -> bool:
        """True while this robot has lately (SUSPECT_MEMORY) seen correctly signed states with
        its id that it did not send.
        """
        return self.impersonated_at + SUSPECT_MEMORY >= self.last_odom_stamp

    def accept(self, state: RobotState, replayed: bool = False) -> None:
        """Keep a valid neighbour state (:meth:`NeighbourTable.admit`); step if it
        completes the pending tick.
        """
        tick, why, kind = self.table.admit(state, replayed)
        if tick is None:
            return self.reject(why, kind or AUTH)
        if self.heard(state.robot_id, tick) and not self.reading:
            self.try_step()
        return None

    def on_delayed(self) -> None:
        """Release the delayed neighbour states that are due."""
        now = time.monotonic()
        while self.delayed and self.delayed[0][0] <= now:
            _, state, replayed = self.delayed.popleft()
            self.accept(state, replayed)
