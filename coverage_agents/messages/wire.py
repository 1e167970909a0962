"""The messages of every tick straight from and to their CDR bytes.

An agent receives one nav_msgs/Odometry and one coverage_msgs/AgentState per robot of the
team every control tick. rclpy builds a Python message object for each (43 us for an
AgentState, 270 us for an Odometry with its two 36-element covariances, measured here);
these decoders read only the fields the controller uses, in a few microseconds, from the
serialized message that a raw subscription hands over. The encoders write the messages the
nodes publish every tick (AgentState, CoverageStatus, WheelTorques, Odometry) as the bytes
rclpy would serialize, for ``Publisher.publish(bytes)``, without building message objects.
The layouts follow the .msg files and the OMG CDR rules (XCDR1: a 4-byte encapsulation
header, then each primitive aligned to its size relative to the end of that header, padding
zero). test_wire.py checks both directions against rclpy's own serialization.

Malformed bytes (too short, an unknown encapsulation, a string running past the end) give
None: the caller rejects and counts the message. No exception escapes for any input.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from typing import NamedTuple, TypeVar

from coverage_agents.messages.ros_math import split_seconds

_ENCAPSULATIONS = {b'\x00\x00': '>', b'\x00\x01': '<'}   # CDR big / little endian
#: The longest string field accepted [bytes]: frame ids and names are short.
MAX_STRING = 256
#: The most vertices a cell polygon may have (a Voronoi cell of N robots has at most N + 3).
MAX_VERTICES = 100_000


class _Reader:
    """Sequential CDR reader over ``data`` (the encapsulation header already checked)."""

    __slots__ = ('data', 'pos', 'order')

    def __init__(self, data: bytes, order: str) -> None:
        self.data = data
        self.pos = 4
        self.order = order

    def _align(self, size: int) -> None:
        self.pos += (-(self.pos - 4)) % size

    def unpack(self, code: str, size: int, count: int = 1) -> tuple[float | int, ...]:
        self._align(size)
        end = self.pos + size * count
        if end > len(self.data):
            raise IndexError('past the end')
        values = struct.unpack_from(f'{self.order}{count}{code}', self.data, self.pos)
        self.pos = end
        return values

    def string(self) -> str:
        (length,) = self.unpack('I', 4)
        n = int(length)
        if not 1 <= n <= MAX_STRING or self.pos + n > len(self.data):
            raise IndexError('bad string length')
        raw = self.data[self.pos:self.pos + n - 1]
        self.pos += n
        return raw.decode('utf-8')

    def raw(self, count: int) -> bytes:
        end = self.pos + count
        if end > len(self.data):
            raise IndexError('past the end')
        out = self.data[self.pos:end]
        self.pos = end
        return out

    def skip(self, size: int, count: int) -> None:
        self._align(size)
        self.pos += size * count
        if self.pos > len(self.data):
            raise IndexError('past the end')


def _reader(data: bytes) -> _Reader | None:
    order = _ENCAPSULATIONS.get(bytes(data[:2]))
    return None if order is None or len(data) < 8 else _Reader(bytes(data), order)


class StateFields(NamedTuple):
    """The fields of a coverage_msgs/AgentState (stamp in seconds, and as its sec and nanosec,
    which the tag covers).
    """

    stamp: float
    frame_id: str
    robot_id: int
    name: str
    tick: int
    x: float
    y: float
    theta: float
    v: float
    w: float
    radius: float
    impersonated: bool = False
    sequence: int = 0
    tag: bytes = bytes(16)
    sec: int = 0
    nanosec: int = 0


class OdometryFields(NamedTuple):
    """The fields of a nav_msgs/Odometry the controller uses (stamp in seconds), and what its
    tag covers: the stamp's sec and nanosec, the child frame and ``values`` (position x y z,
    orientation x y z w, linear x y z, angular x y z).
    """

    stamp: float
    frame_id: str
    x: float
    y: float
    qx: float
    qy: float
    qz: float
    qw: float
    v: float       # twist.linear.x
    w: float       # twist.angular.z
    child_frame_id: str = ''
    values: tuple[float, ...] = ()
    sec: int = 0
    nanosec: int = 0


def _stamp(r: _Reader) -> float:
    sec, nanosec = _time(r)
    return float(sec) + 1e-9 * float(nanosec)


def _time(r: _Reader) -> tuple[int, int]:
    return int(r.unpack('i', 4)[0]), int(r.unpack('I', 4)[0])


def _seconds(sec: int, nanosec: int) -> float:
    return float(sec) + 1e-9 * float(nanosec)


_T = TypeVar('_T')


def _decoded(data: bytes, read: Callable[[_Reader], _T]) -> _T | None:
    """``read`` applied to a reader over ``data``; None when the bytes are malformed."""
    r = _reader(data)
    if r is None:
        return None
    try:
        return read(r)
    except (IndexError, struct.error, UnicodeDecodeError):
        return None


#: The encapsulation header's first two bytes that rclpy writes here: CDR little endian.
LITTLE_ENDIAN = b'\x00\x01'
#: A stamp to encode: a time [s] (>= 0; rounded to the nanosecond), or its (sec, nanosec)
#: exactly as a received message had them.
Stamp = float | tuple[int, int]
#: The bytes that end an AgentState, a CoverageStatus and a WheelTorques: the sequence (u64,
#: aligned to 8) and the tag (16 bytes) of their signature (:mod:`coverage_agents.messages.auth`).
SIGNATURE_BYTES = 24
_STAMP_LEN = struct.Struct('<iII')    # header stamp and the length of its frame_id
_ID_LEN = struct.Struct('<II')        # robot_id and the length of the name
_STATE_TAIL = struct.Struct('<Q6d?7xQ16s')   # tick, x, y, theta, v, w, radius, impersonated,
#                                               sequence, tag


def _string_at(data: bytes, pos: int, n: int) -> str:
    """The CDR string of ``n`` bytes (with its NUL) at ``pos``; IndexError when malformed."""
    if not 1 <= n <= MAX_STRING or pos + n > len(data):
        raise IndexError('bad string length')
    return data[pos:pos + n - 1].decode('utf-8')


def _header_little_endian(data: bytes) -> tuple[int, int, str, int]:
    """(sec, nanosec, frame_id, the position after them aligned to 4) of a std_msgs/Header
    at the start of a little-endian CDR message.
    """
    sec, nanosec, n = _STAMP_LEN.unpack_from(data, 4)
    frame_id = _string_at(data, 16, n)
    pos = 16 + n
    return sec, nanosec, frame_id, pos + (-pos) % 4


def _fast_or_generic(data: bytes, fast: Callable[[bytes], _T],
                     read: Callable[[_Reader], _T]) -> _T | None:
    """``fast`` on little-endian bytes (the usual case), else the generic ``read``; None when
    the bytes are malformed.
    """
    if data[:2] == LITTLE_ENDIAN:
        try:
            return fast(data)
        except (IndexError, struct.error, UnicodeDecodeError):
            return None
    return _decoded(data, read)


def _state_little_endian(data: bytes) -> StateFields:
    """An AgentState in little-endian CDR, with precompiled layouts (3 us instead of 12)."""
    sec, nanosec, frame_id, pos = _header_little_endian(data)
    robot_id, n = _ID_LEN.unpack_from(data, pos)
    name = _string_at(data, pos + 8, n)
    pos += 8 + n
    pos += (4 - pos) % 8
    tick, x, y, theta, v, w, radius, impersonated, sequence, tag = \
        _STATE_TAIL.unpack_from(data, pos)
    return StateFields(_seconds(sec, nanosec), frame_id, robot_id, name, tick, x, y, theta, v,
                       w, radius, impersonated, sequence, tag, sec, nanosec)


def _state(r: _Reader) -> StateFields:
    sec, nanosec = _time(r)
    frame_id = r.string()
    (robot_id,) = r.unpack('I', 4)
    name = r.string()
    (tick,) = r.unpack('Q', 8)
    x, y, theta, v, w, radius = (float(c) for c in r.unpack('d', 8, 6))
    (impersonated,) = r.unpack('?', 1)
    (sequence,) = r.unpack('Q', 8)
    tag = r.raw(16)
    return StateFields(_seconds(sec, nanosec), frame_id, int(robot_id), name, int(tick), x, y,
                       theta, v, w, radius, bool(impersonated), int(sequence), tag, sec,
                       nanosec)


def decode_agent_state(data: bytes) -> StateFields | None:
    """The AgentState serialized in ``data``, or None when the bytes are not one."""
    return _fast_or_generic(data, _state_little_endian, _state)


class CellFields(NamedTuple):
    """What a drawing and a progress line need of a coverage_msgs/CoverageStatus (stamp in
    seconds).
    """

    stamp: float
    frame_id: str
    robot_id: int
    tick: int
    polygon: list[tuple[float, float]]
    centroid: tuple[float, float]
    position_error: float


def _status_head(r: _Reader) -> tuple[int, int, str, int, int, tuple[float | int, ...]]:
    """(sec, nanosec, frame_id, robot_id, tick, the cell's vertices x y z flat) of a
    CoverageStatus.
    """
    sec, nanosec = _time(r)
    frame_id = r.string()
    (robot_id,) = r.unpack('I', 4)
    (tick,) = r.unpack('Q', 8)
    (count,) = r.unpack('I', 4)
    if count > MAX_VERTICES:
        raise IndexError('too many vertices')
    return sec, nanosec, frame_id, int(robot_id), int(tick), r.unpack('f', 4, 3 * int(count))


def _points(flat: Sequence[float | int]) -> list[tuple[float, float]]:
    return [(float(flat[k]), float(flat[k + 1])) for k in range(0, len(flat), 3)]


class StatusFields(NamedTuple):
    """Every field of a coverage_msgs/CoverageStatus (stamp in seconds and as sec, nanosec;
    the cell's vertices as (x, y), their z being 0).
    """

    stamp: float
    sec: int
    nanosec: int
    frame_id: str
    robot_id: int
    tick: int
    polygon: list[tuple[float, float]]
    cell_mass: float
    centroid: tuple[float, float]
    position_error: float
    cell_cost: float
    neighbour_count: int
    cell_exact: bool
    v_desired: float
    w_desired: float
    repulsing_neighbours: int
    compute_time: float
    rejected_messages: int
    braking: str
    step_interval: float
    max_neighbour_age: float
    density_stamp: float
    density_changes: int
    impersonations: int
    suspect_robots: tuple[int, ...]
    rejected_unauthenticated: int
    rejected_implausible: int
    odometry_writers: int
    sequence: int
    tag: bytes

    def cell(self) -> CellFields:
        """What a drawing and a progress line use of the status."""
        return CellFields(self.stamp, self.frame_id, self.robot_id, self.tick, self.polygon,
                          self.centroid, self.position_error)


def _status(r: _Reader) -> StatusFields:
    sec, nanosec, frame_id, robot_id, tick, flat = _status_head(r)
    if any(flat[k] != 0.0 for k in range(2, len(flat), 3)):
        raise IndexError('a cell vertex with z != 0')   # the tag covers x, y only
    mass, cx, cy, cz, error, cost = (float(c) for c in r.unpack('d', 8, 6))
    if cz != 0.0:
        raise IndexError('a centroid with z != 0')
    (neighbours,) = r.unpack('I', 4)
    (exact,) = r.unpack('?', 1)
    v_d, w_d = (float(c) for c in r.unpack('d', 8, 2))
    (repulsing,) = r.unpack('I', 4)
    (compute,) = r.unpack('d', 8)
    (rejected,) = r.unpack('Q', 8)
    braking = r.string()
    interval, age = (float(c) for c in r.unpack('d', 8, 2))
    (density_stamp,) = r.unpack('d', 8)
    (density_changes,) = r.unpack('I', 4)
    (impersonations,) = r.unpack('Q', 8)
    (n_suspects,) = r.unpack('I', 4)
    if n_suspects > MAX_VERTICES:
        raise IndexError('too many suspects')
    suspects = tuple(int(i) for i in r.unpack('I', 4, int(n_suspects)))
    unauthenticated, implausible = (int(c) for c in r.unpack('Q', 8, 2))
    (writers,) = r.unpack('I', 4)
    (sequence,) = r.unpack('Q', 8)
    tag = r.raw(16)
    return StatusFields(_seconds(sec, nanosec), sec, nanosec, frame_id, robot_id, tick,
                        _points(flat), mass, (cx, cy), error, cost, int(neighbours),
                        bool(exact), v_d, w_d, int(repulsing), float(compute), int(rejected),
                        braking, interval, age, float(density_stamp), int(density_changes),
                        int(impersonations), suspects,
                        unauthenticated, implausible, int(writers), int(sequence), tag)


_STATUS_ID = struct.Struct('<I')
_STATUS_TICK_COUNT = struct.Struct('<QI')    # tick, vertex count
_STATUS_CELL = struct.Struct('<6dI?')        # mass, centroid x y z, error, cost, neighbours,
#                                              exact
_STATUS_LAW = struct.Struct('<2dI')          # v_d, w_d, repulsing
_STATUS_TIMING = struct.Struct('<dQI')       # compute time, rejected, braking's length
_STATUS_AGES = struct.Struct('<3dI')         # step interval, neighbour age, density stamp,
#                                              density changes
_STATUS_SUSPECTS = struct.Struct('<QI')      # impersonations, suspect count
_STATUS_COUNTS = struct.Struct('<2QI')       # rejected unauthenticated, implausible, writers
_STATUS_SIGNED = struct.Struct('<Q16s')      # sequence, tag


def _align8(pos: int) -> int:
    """``pos`` moved on to the next multiple of 8 of the CDR payload (which starts at 4)."""
    return pos + (4 - pos) % 8


def _status_little_endian(data: bytes) -> StatusFields:
    """A CoverageStatus in little-endian CDR with precompiled layouts (the generic reader,
    :func:`_status`, is its reference: test_wire checks that they agree).
    """
    sec, nanosec, frame_id, pos = _header_little_endian(data)
    (robot_id,) = _STATUS_ID.unpack_from(data, pos)
    pos = _align8(pos + 4)
    tick, count = _STATUS_TICK_COUNT.unpack_from(data, pos)
    if count > MAX_VERTICES:
        raise IndexError('too many vertices')
    pos += 12
    flat = struct.unpack_from(f'<{3 * count}f', data, pos)
    if any(flat[k] != 0.0 for k in range(2, len(flat), 3)):
        raise IndexError('a cell vertex with z != 0')   # the tag covers x, y only
    pos = _align8(pos + 12 * count)
    mass, cx, cy, cz, error, cost, neighbours, exact = _STATUS_CELL.unpack_from(data, pos)
    if cz != 0.0:
        raise IndexError('a centroid with z != 0')
    pos = _align8(pos + _STATUS_CELL.size)
    v_d, w_d, repulsing = _STATUS_LAW.unpack_from(data, pos)
    pos = _align8(pos + _STATUS_LAW.size)
    compute, rejected, n = _STATUS_TIMING.unpack_from(data, pos)
    braking = _string_at(data, pos + _STATUS_TIMING.size, n)
    pos = _align8(pos + _STATUS_TIMING.size + n)
    interval, age, density_stamp, density_changes = _STATUS_AGES.unpack_from(data, pos)
    pos = _align8(pos + _STATUS_AGES.size)
    impersonations, n_suspects = _STATUS_SUSPECTS.unpack_from(data, pos)
    if n_suspects > MAX_VERTICES:
        raise IndexError('too many suspects')
    pos += _STATUS_SUSPECTS.size
    suspects = struct.unpack_from(f'<{n_suspects}I', data, pos)
    pos = _align8(pos + 4 * n_suspects)
    unauthenticated, implausible, writers = _STATUS_COUNTS.unpack_from(data, pos)
    pos = _align8(pos + _STATUS_COUNTS.size)
    sequence, tag = _STATUS_SIGNED.unpack_from(data, pos)
    return StatusFields(_seconds(sec, nanosec), sec, nanosec, frame_id, robot_id, tick,
                        _points(flat), mass, (cx, cy), error, cost, neighbours, exact, v_d,
                        w_d, repulsing, compute, rejected, braking, interval, age,
                        density_stamp, density_changes, impersonations, suspects,
                        unauthenticated, implausible, writers, sequence, tag)


def _robot_id(r: _Reader) -> int:
    _time(r)
    r.string()
    return int(r.unpack('I', 4)[0])


def robot_id_of(data: bytes) -> int | None:
    """The robot id of the AgentState or CoverageStatus serialized in ``data`` (both begin
    with a std_msgs/Header and the uint32 robot_id; nothing else is read: a reader that keeps
    messages per robot and decodes them later), or None when the bytes do not reach it.
    """
    if data[:2] == LITTLE_ENDIAN:
        try:
            pos = _header_little_endian(data)[3]
            return int(_STATUS_ID.unpack_from(data, pos)[0])
        except (IndexError, struct.error, UnicodeDecodeError):
            return None
    return _decoded(data, _robot_id)


def _robot_stamp(r: _Reader) -> tuple[int, float]:
    sec, nanosec = _time(r)
    r.string()
    return int(r.unpack('I', 4)[0]), _seconds(sec, nanosec)


def peek_state(data: bytes) -> tuple[int, float] | None:
    """(robot id, stamp [s]) of the AgentState serialized in ``data``, read without decoding
    the rest (what a reader that checks states later needs to know on arrival: whose state it
    is, of which tick), or None when the bytes do not reach them. The same values as
    :func:`decode_agent_state` gives of a well-formed state.
    """
    if data[:2] == LITTLE_ENDIAN:
        try:
            sec, nanosec, n = _STAMP_LEN.unpack_from(data, 4)
            pos = 16 + n
            (robot_id,) = _STATUS_ID.unpack_from(data, pos + (-pos) % 4)
        except struct.error:
            return None
        return int(robot_id), _seconds(sec, nanosec)
    return _decoded(data, _robot_stamp)


def decode_status(data: bytes) -> StatusFields | None:
    """Every field of the CoverageStatus serialized in ``data`` (for its verification), or
    None when the bytes are not one.
    """
    return _fast_or_generic(data, _status_little_endian, _status)


def decode_clock(data: bytes) -> float | None:
    """The time [s] of the rosgraph_msgs/Clock in ``data``, or None."""
    return _decoded(data, _stamp)


class TorqueFields(NamedTuple):
    """The fields of a coverage_msgs/WheelTorques (stamp in seconds and as sec, nanosec)."""

    stamp: float
    frame_id: str
    right: float
    left: float
    sequence: int = 0
    tag: bytes = bytes(16)
    sec: int = 0
    nanosec: int = 0


def _torques(r: _Reader) -> TorqueFields:
    sec, nanosec = _time(r)
    frame_id = r.string()
    right, left = (float(c) for c in r.unpack('d', 8, 2))
    (sequence,) = r.unpack('Q', 8)
    tag = r.raw(16)
    return TorqueFields(_seconds(sec, nanosec), frame_id, right, left, int(sequence), tag,
                        sec, nanosec)


def decode_wheel_torques(data: bytes) -> TorqueFields | None:
    """The coverage_msgs/WheelTorques in ``data``, or None."""
    return _decoded(data, _torques)


class TwistFields(NamedTuple):
    """The fields of a geometry_msgs/TwistStamped: stamp [s] (and sec, nanosec), frame id,
    ``twist`` (linear x y z, angular x y z).
    """

    stamp: float
    frame_id: str
    twist: tuple[float, ...]
    sec: int = 0
    nanosec: int = 0


def _twist(r: _Reader) -> TwistFields:
    sec, nanosec = _time(r)
    frame_id = r.string()
    twist = tuple(float(c) for c in r.unpack('d', 8, 6))
    return TwistFields(_seconds(sec, nanosec), frame_id, twist, sec, nanosec)


def decode_twist_stamped(data: bytes) -> TwistFields | None:
    """The geometry_msgs/TwistStamped in ``data``, or None."""
    return _decoded(data, _twist)


def _odometry(r: _Reader) -> OdometryFields:
    sec, nanosec = _time(r)
    frame_id = r.string()
    child = r.string()
    pose = tuple(float(c) for c in r.unpack('d', 8, 7))
    r.skip(8, 36)                   # pose covariance
    twist = tuple(float(c) for c in r.unpack('d', 8, 6))
    r.skip(8, 36)                   # twist covariance
    x, y, _z, qx, qy, qz, qw = pose
    return OdometryFields(_seconds(sec, nanosec), frame_id, x, y, qx, qy, qz, qw, twist[0],
                          twist[5], child, pose + twist, sec, nanosec)


def _odometry_little_endian(data: bytes) -> OdometryFields:
    """An Odometry in little-endian CDR, with precompiled layouts (as the AgentState)."""
    sec, nanosec, frame_id, pos = _header_little_endian(data)
    (n,) = _U32.unpack_from(data, pos)
    child = _string_at(data, pos + 4, n)
    pos += 4 + n
    pos += (4 - pos) % 8
    values = _ODOM_BODY.unpack_from(data, pos)
    x, y, _z, qx, qy, qz, qw, v, _vy, _vz, _wx, _wy, w = values
    return OdometryFields(_seconds(sec, nanosec), frame_id, x, y, qx, qy, qz, qw, v, w, child,
                          values, sec, nanosec)


def decode_odometry(data: bytes) -> OdometryFields | None:
    """The Odometry serialized in ``data`` (pose and twist, covariances skipped), or None
    when the bytes are not one.
    """
    return _fast_or_generic(data, _odometry_little_endian, _odometry)


class TagsFields(NamedTuple):
    """The fields of a coverage_msgs/Tags: stamp [s] (and sec, nanosec), frame id, sequence,
    and the tag of each robot id (``tags``: 16 bytes each).
    """

    stamp: float
    sec: int
    nanosec: int
    frame_id: str
    sequence: int
    robot_ids: tuple[int, ...]
    tags: bytes

    def tag_of(self, robot_id: int) -> bytes | None:
        """The tag for ``robot_id``, or None when there is none."""
        try:
            k = self.robot_ids.index(robot_id)
        except ValueError:
            return None
        return self.tags[16 * k:16 * k + 16]


def _tags(r: _Reader) -> TagsFields:
    sec, nanosec = _time(r)
    frame_id = r.string()
    (sequence,) = r.unpack('Q', 8)
    (count,) = r.unpack('I', 4)
    if count > MAX_VERTICES:
        raise IndexError('too many robots')
    ids = tuple(int(i) for i in r.unpack('I', 4, int(count)))
    (length,) = r.unpack('I', 4)
    if length != 16 * count:
        raise IndexError('not 16 bytes of tag per robot')
    tags = r.raw(int(length))
    return TagsFields(_seconds(sec, nanosec), sec, nanosec, frame_id, int(sequence), ids, tags)


_SEQUENCE_COUNT = struct.Struct('<QI')


def _tags_little_endian(data: bytes) -> TagsFields:
    """A coverage_msgs/Tags in little-endian CDR, with precompiled layouts (an agent reads
    the driver's tags of every robot each tick: 4 us instead of 22).
    """
    sec, nanosec, frame_id, pos = _header_little_endian(data)
    pos += (4 - pos) % 8
    sequence, count = _SEQUENCE_COUNT.unpack_from(data, pos)
    if count > MAX_VERTICES:
        raise IndexError('too many robots')
    layout = _array_layout('I', count)
    pos += 12
    ids = layout.unpack_from(data, pos)
    pos += layout.size
    (length,) = _U32.unpack_from(data, pos)
    pos += 4
    if length != 16 * count or pos + length > len(data):
        raise IndexError('not 16 bytes of tag per robot')
    return TagsFields(_seconds(sec, nanosec), sec, nanosec, frame_id, sequence, ids,
                      data[pos:pos + length])


def decode_tags(data: bytes) -> TagsFields | None:
    """The coverage_msgs/Tags in ``data``, or None (also when it does not hold 16 bytes of
    tag per robot id).
    """
    return _fast_or_generic(data, _tags_little_endian, _tags)


def _pose_stamped(r: _Reader) -> OdometryFields:
    sec, nanosec = _time(r)
    frame_id = r.string()
    pose = tuple(float(c) for c in r.unpack('d', 8, 7))
    x, y, _z, qx, qy, qz, qw = pose
    return OdometryFields(_seconds(sec, nanosec), frame_id, x, y, qx, qy, qz, qw, math.nan,
                          math.nan, '', pose, sec, nanosec)


def decode_pose_stamped(data: bytes) -> OdometryFields | None:
    """The geometry_msgs/PoseStamped serialized in ``data`` as OdometryFields (what a
    motion-capture driver gives: no twist, v = w = NaN), or None when the bytes are not one.
    """
    return _decoded(data, _pose_stamped)


# -- encoding ---------------------------------------------------------------------------------
_U32 = struct.Struct('<I')
_TIME = struct.Struct('<iI')
_U64 = struct.Struct('<Q')
_ODOM_BODY = struct.Struct('<7d288x6d288x')   # pose, its covariance (zero), twist, covariance
_TWIST = struct.Struct('<6d')
_POSE = struct.Struct('<7d')
#: A run of fixed fields written in one pack (_Writer.run): (struct code, CDR alignment) each.
_Run = tuple[tuple[str, int], ...]
#: The runs of fixed fields of a CoverageStatus between its variable parts:
#: robot_id, tick, the cell's vertex count
_RUN_STATUS_ID: _Run = (('I', 4), ('Q', 8), ('I', 4))
#: mass, centroid x y z, position error, cost; neighbours, exact; v_d, w_d; repulsing;
#: compute time, rejected
_RUN_STATUS_CELL: _Run = (('6d', 8), ('I?', 4), ('2d', 8), ('I', 4), ('dQ', 8))
#: step interval, neighbour age; density stamp, changes; impersonations; suspect count
_RUN_STATUS_COUNTS: _Run = (('2d', 8), ('dI', 8), ('Q', 8), ('I', 4))
#: rejected unauthenticated, implausible; odometry writers; sequence; tag
_RUN_STATUS_END: _Run = (('2Q', 8), ('I', 4), ('Q', 8), ('16s', 1))
#: a WheelTorques' right, left; sequence; tag
_RUN_TORQUES: _Run = (('2d', 8), ('Q', 8), ('16s', 1))


_ARRAYS: dict[tuple[str, int], struct.Struct] = {}


def _array_layout(code: str, count: int) -> struct.Struct:
    """The little-endian layout of ``count`` values of struct ``code`` (compiled once per
    code and count, for the first 1024 of them).
    """
    layout = _ARRAYS.get((code, count))
    if layout is None:
        layout = struct.Struct(f'<{count}{code}')
        if len(_ARRAYS) < 1024:
            _ARRAYS[code, count] = layout
    return layout


_RUNS: dict[tuple[_Run, int], struct.Struct] = {}


def _run_layout(run: _Run, offset: int) -> struct.Struct:
    """The little-endian layout of the fields of ``run`` ((struct code, CDR alignment) each,
    in order) written from an offset of ``offset`` modulo 8 past the encapsulation header:
    the alignment padding (zero bytes) is in the layout. Compiled once per run and offset.
    """
    layout = _RUNS.get((run, offset))
    if layout is None:
        fmt, pos = '<', offset
        for code, align in run:
            pad = (-pos) % align
            fmt += f'{pad}x{code}' if pad else code
            pos += pad + struct.calcsize('<' + code)
        layout = _RUNS[run, offset] = struct.Struct(fmt)
    return layout


class _Writer:
    """Sequential little-endian CDR writer; :meth:`data` gives the serialized message."""

    __slots__ = ('parts', 'pos')

    def __init__(self) -> None:
        self.parts: list[bytes] = [LITTLE_ENDIAN + b'\x00\x00']
        self.pos = 0      # relative to the end of the encapsulation header

    def pack(self, layout: struct.Struct, align: int,
             *values: float | int | bool | bytes) -> None:
        pad = (-self.pos) % align
        if pad:
            self.parts.append(b'\x00' * pad)
        self.parts.append(layout.pack(*values))
        self.pos += pad + layout.size

    def run(self, run: _Run, *values: float | int | bool | bytes) -> None:
        """The fields of ``run`` (:func:`_run_layout`) in one pack: what as many
        :meth:`pack` calls would write.
        """
        layout = _run_layout(run, self.pos % 8)
        self.parts.append(layout.pack(*values))
        self.pos += layout.size

    def string(self, text: str) -> None:
        raw = text.encode('utf-8') + b'\x00'
        self.pack(_U32, 4, len(raw))
        self.parts.append(raw)
        self.pos += len(raw)

    def header(self, stamp: Stamp, frame_id: str) -> None:
        self.pack(_TIME, 4, *(stamp if isinstance(stamp, tuple) else split_seconds(stamp)))
        self.string(frame_id)

    def data(self) -> bytes:
        return b''.join(self.parts)


def encode_agent_state(stamp: Stamp, frame_id: str, robot_id: int, name: str, tick: int,
                       x: float, y: float, theta: float, v: float, w: float, radius: float,
                       impersonated: bool = False, sequence: int = 0,
                       tag: bytes = bytes(16)) -> bytes:
    """A coverage_msgs/AgentState as rclpy serializes it (``stamp``: see :data:`Stamp`)."""
    out = _Writer()
    out.header(stamp, frame_id)
    out.pack(_U32, 4, robot_id)
    out.string(name)
    out.pack(_STATE_TAIL, 8, tick, x, y, theta, v, w, radius, impersonated, sequence, tag)
    return out.data()


def encode_wheel_torques(stamp: Stamp, frame_id: str, right: float, left: float,
                         sequence: int = 0, tag: bytes = bytes(16)) -> bytes:
    """A coverage_msgs/WheelTorques as rclpy serializes it."""
    out = _Writer()
    out.header(stamp, frame_id)
    out.run(_RUN_TORQUES, right, left, sequence, tag)
    return out.data()


def encode_twist_stamped(stamp: float, frame_id: str, v: float, w: float) -> bytes:
    """A geometry_msgs/TwistStamped with only linear.x = v and angular.z = w non-zero."""
    out = _Writer()
    out.header(stamp, frame_id)
    out.pack(_TWIST, 8, v, 0.0, 0.0, 0.0, 0.0, w)
    return out.data()


def encode_odometry(stamp: float, frame_id: str, child_frame_id: str, x: float, y: float,
                    qz: float, qw: float, v: float, w: float) -> bytes:
    """A nav_msgs/Odometry of a planar robot: position (x, y, 0), orientation (0, 0, qz, qw),
    twist linear.x = v and angular.z = w, everything else (covariances too) zero.
    """
    out = _Writer()
    out.header(stamp, frame_id)
    out.string(child_frame_id)
    out.pack(_ODOM_BODY, 8, x, y, 0.0, 0.0, 0.0, qz, qw, v, 0.0, 0.0, 0.0, 0.0, w)
    return out.data()


def encode_pose_stamped(stamp: float, frame_id: str, x: float, y: float, qz: float,
                        qw: float) -> bytes:
    """A geometry_msgs/PoseStamped of a planar pose: position (x, y, 0), orientation
    (0, 0, qz, qw).
    """
    out = _Writer()
    out.header(stamp, frame_id)
    out.pack(_POSE, 8, x, y, 0.0, 0.0, 0.0, qz, qw)
    return out.data()


def encode_coverage_status(*, stamp: Stamp, frame_id: str, robot_id: int, tick: int,
                           polygon: Sequence[tuple[float, float]], cell_mass: float,
                           centroid: tuple[float, float], position_error: float,
                           cell_cost: float, neighbour_count: int, cell_exact: bool,
                           v_desired: float, w_desired: float, repulsing_neighbours: int,
                           compute_time: float, rejected_messages: int, braking: str,
                           step_interval: float, max_neighbour_age: float,
                           density_stamp: float = 0.0, density_changes: int = 0,
                           impersonations: int = 0, suspect_robots: Sequence[int] = (),
                           rejected_unauthenticated: int = 0, rejected_implausible: int = 0,
                           odometry_writers: int = 0, sequence: int = 0,
                           tag: bytes = bytes(16)) -> bytes:
    """A coverage_msgs/CoverageStatus as rclpy serializes it (the cell's vertices become
    geometry_msgs/Point32 with z = 0, so float32 as there).
    """
    out = _Writer()
    out.header(stamp, frame_id)
    out.run(_RUN_STATUS_ID, robot_id, tick, len(polygon))
    if polygon:
        out.pack(_array_layout('f', 3 * len(polygon)), 4,
                 *(c for x, y in polygon for c in (x, y, 0.0)))
    out.run(_RUN_STATUS_CELL, cell_mass, centroid[0], centroid[1], 0.0, position_error, cell_cost,
            neighbour_count, cell_exact, v_desired, w_desired, repulsing_neighbours,
            compute_time, rejected_messages)
    out.string(braking)
    out.run(_RUN_STATUS_COUNTS, step_interval, max_neighbour_age, density_stamp, density_changes,
            impersonations, len(suspect_robots))
    if suspect_robots:
        out.pack(_array_layout('I', len(suspect_robots)), 4, *suspect_robots)
    out.run(_RUN_STATUS_END, rejected_unauthenticated, rejected_implausible, odometry_writers,
            sequence, tag)
    return out.data()


def encode_tags(stamp: float, frame_id: str, sequence: int, robot_ids: Sequence[int],
                tags: bytes) -> bytes:
    """A coverage_msgs/Tags (``tags``: 16 bytes per robot id, in their order)."""
    out = _Writer()
    out.header(stamp, frame_id)
    out.pack(_U64, 8, sequence)
    out.pack(_U32, 4, len(robot_ids))
    if robot_ids:
        out.pack(_array_layout('I', len(robot_ids)), 4, *robot_ids)
    out.pack(_U32, 4, len(tags))
    out.parts.append(bytes(tags))
    out.pos += len(tags)
    return out.data()
