"""Decoding of the two messages every agent takes each tick straight from their CDR bytes.

An agent receives one nav_msgs/Odometry and one coverage_msgs/AgentState per robot of the
team every control tick. rclpy builds a Python message object for each (43 us for an
AgentState, 270 us for an Odometry with its two 36-element covariances, measured here);
these decoders read only the fields the controller uses, in a few microseconds, from the
serialized message that a raw subscription hands over. The layouts follow the .msg files
and the OMG CDR rules (XCDR1: a 4-byte encapsulation header, then each primitive aligned
to its size relative to the end of that header). test_wire.py checks them against rclpy's
own serialization.

Malformed bytes (too short, an unknown encapsulation, a string running past the end) give
None: the caller rejects and counts the message. No exception escapes for any input.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

_ENCAPSULATIONS = {b'\x00\x00': '>', b'\x00\x01': '<'}   # CDR big / little endian
#: The longest string field accepted [bytes]: frame ids and names are short.
MAX_STRING = 256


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

    def skip(self, size: int, count: int) -> None:
        self._align(size)
        self.pos += size * count
        if self.pos > len(self.data):
            raise IndexError('past the end')


def _reader(data: bytes) -> _Reader | None:
    order = _ENCAPSULATIONS.get(bytes(data[:2]))
    return None if order is None or len(data) < 8 else _Reader(bytes(data), order)


class StateFields(NamedTuple):
    """The fields of a coverage_msgs/AgentState (stamp in seconds)."""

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


class OdometryFields(NamedTuple):
    """The fields of a nav_msgs/Odometry the controller uses (stamp in seconds)."""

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


def _stamp(r: _Reader) -> float:
    sec, nanosec = r.unpack('i', 4)[0], r.unpack('I', 4)[0]
    return float(sec) + 1e-9 * float(nanosec)


def decode_agent_state(data: bytes) -> StateFields | None:
    """The AgentState serialized in ``data``, or None when the bytes are not one."""
    r = _reader(data)
    if r is None:
        return None
    try:
        stamp = _stamp(r)
        frame_id = r.string()
        (robot_id,) = r.unpack('I', 4)
        name = r.string()
        (tick,) = r.unpack('Q', 8)
        x, y, theta, v, w, radius = (float(c) for c in r.unpack('d', 8, 6))
    except (IndexError, struct.error, UnicodeDecodeError):
        return None
    return StateFields(stamp, frame_id, int(robot_id), name, int(tick), x, y, theta, v, w,
                       radius)


def decode_odometry(data: bytes) -> OdometryFields | None:
    """The Odometry serialized in ``data`` (pose and twist, covariances skipped), or None
    when the bytes are not one.
    """
    r = _reader(data)
    if r is None:
        return None
    try:
        stamp = _stamp(r)
        frame_id = r.string()
        r.string()                      # child_frame_id
        x, y, _z, qx, qy, qz, qw = (float(c) for c in r.unpack('d', 8, 7))
        r.skip(8, 36)                   # pose covariance
        lin = r.unpack('d', 8, 3)
        ang = r.unpack('d', 8, 3)
        r.skip(8, 36)                   # twist covariance
    except (IndexError, struct.error, UnicodeDecodeError):
        return None
    return OdometryFields(stamp, frame_id, x, y, qx, qy, qz, qw, float(lin[0]), float(ang[2]))
