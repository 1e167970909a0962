"""The CDR decoders and encoders of coverage_agents.messages.wire against rclpy's own
serialization.
"""

import math
import random
import re
import struct

import pytest
from coverage_msgs.msg import AgentState, CoverageStatus, Tags, WheelTorques
from geometry_msgs.msg import Point, Point32, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message

from coverage_agents.messages import wire
from coverage_agents.messages.ros_math import from_stamp, split_seconds
from coverage_agents.messages.wire import (
    _decoded,
    _Reader,
    _robot_stamp,
    _status,
    _tags,
    decode_agent_state,
    decode_odometry,
    decode_status,
    decode_tags,
    decode_twist_stamped,
    decode_wheel_torques,
    encode_agent_state,
    encode_coverage_status,
    encode_odometry,
    encode_tags,
    encode_twist_stamped,
    encode_wheel_torques,
    peek_state,
    robot_id_of,
)
from coverage_agents.nodes.ros_common import to_time


def random_state(rng):
    m = AgentState()
    m.header.stamp.sec = rng.randrange(0, 2**31)
    m.header.stamp.nanosec = rng.randrange(0, 10**9)
    m.header.frame_id = rng.choice(['world', 'w', 'map_frame_abc', ''])
    m.robot_id = rng.randrange(0, 2**32)
    m.name = rng.choice(['robot_0', 'robot_12345', 'r', 'ünïcode'])
    m.tick = rng.randrange(0, 2**64)
    m.x, m.y, m.theta, m.v, m.w, m.radius = (rng.uniform(-1e3, 1e3) for _ in range(6))
    m.impersonated = rng.random() < 0.5
    m.sequence = rng.randrange(0, 2**64)
    m.tag = [rng.randrange(256) for _ in range(16)]
    return m


@pytest.mark.parametrize('seed', range(20))
def test_agent_state_fields_equal_rclpys(seed):
    m = random_state(random.Random(seed))
    d = decode_agent_state(serialize_message(m))
    assert d is not None
    assert d.stamp == from_stamp(m.header.stamp)
    assert (d.frame_id, d.robot_id, d.name, d.tick) == (m.header.frame_id, m.robot_id, m.name,
                                                          m.tick)
    assert (d.x, d.y, d.theta, d.v, d.w, d.radius) == (m.x, m.y, m.theta, m.v, m.w, m.radius)
    assert (d.impersonated, d.sequence, d.tag) == (m.impersonated, m.sequence, bytes(m.tag))
    assert (d.sec, d.nanosec) == (m.header.stamp.sec, m.header.stamp.nanosec)


@pytest.mark.parametrize('seed', range(10))
def test_odometry_fields_equal_rclpys(seed):
    rng = random.Random(seed)
    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = rng.randrange(0, 1000), rng.randrange(0, 10**9)
    m.header.frame_id = rng.choice(['world', 'odom'])
    m.child_frame_id = rng.choice(['robot_0/base_link', 'b', ''])
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z = (rng.uniform(-5, 5) for _ in range(3))
    q.x, q.y, q.z, q.w = (rng.uniform(-1, 1) for _ in range(4))
    m.pose.covariance = [rng.random() for _ in range(36)]
    m.twist.twist.linear.x, m.twist.twist.angular.z = rng.uniform(-1, 1), rng.uniform(-9, 9)
    m.twist.twist.linear.y = math.pi   # not read, must not shift what is
    d = decode_odometry(serialize_message(m))
    assert d is not None
    assert (d.stamp, d.frame_id) == (from_stamp(m.header.stamp), m.header.frame_id)
    assert (d.x, d.y, d.qx, d.qy, d.qz, d.qw) == (p.x, p.y, q.x, q.y, q.z, q.w)
    assert (d.v, d.w) == (m.twist.twist.linear.x, m.twist.twist.angular.z)
    lin, ang = m.twist.twist.linear, m.twist.twist.angular
    assert d.child_frame_id == m.child_frame_id
    assert d.values == (p.x, p.y, p.z, q.x, q.y, q.z, q.w, lin.x, lin.y, lin.z, ang.x, ang.y,
                        ang.z)
    assert (d.sec, d.nanosec) == (m.header.stamp.sec, m.header.stamp.nanosec)


@pytest.mark.parametrize('seed', range(20))
def test_peeked_robot_and_stamp_are_the_decoded_ones(seed):
    # What an agent reads of a state on arrival (it decodes and checks it later): the fast
    # little-endian path and the generic reader give what the full decoder gives.
    data = serialize_message(random_state(random.Random(seed)))
    d = decode_agent_state(data)
    assert d is not None
    assert peek_state(data) == (d.robot_id, d.stamp)
    assert _decoded(data, _robot_stamp) == (d.robot_id, d.stamp)


def test_peek_of_truncated_or_foreign_bytes_gives_none():
    data = serialize_message(random_state(random.Random(3)))
    d = decode_agent_state(data)
    assert d is not None
    pos = 16 + len(d.frame_id.encode()) + 1
    end = pos + (-pos) % 4 + 4     # the robot id is the last byte read
    assert peek_state(data[:end]) == (d.robot_id, d.stamp)
    assert all(peek_state(data[:k]) is None for k in range(end))
    assert peek_state(b'\x01\x07\x00\x00' + data[4:]) is None


def test_malformed_bytes_give_none_never_raise():
    good = serialize_message(random_state(random.Random(1)))
    assert decode_agent_state(good) is not None
    rng = random.Random(7)
    cases = [b'', b'\x00', b'\x00\x01\x00\x00', b'\x01\x07\x00\x00' + good[4:], good[:-1],
             good[:20], bytes(rng.randrange(256) for _ in range(100))]
    # a string length that runs past the end
    cases.append(good[:12] + (10**6).to_bytes(4, 'little') + good[16:])
    for data in cases:
        assert decode_agent_state(data) is None
        assert decode_odometry(data) is None
    # every truncation of a valid odometry is rejected
    odom = serialize_message(Odometry())
    assert decode_odometry(odom) is not None
    assert all(decode_odometry(odom[:k]) is None for k in range(0, len(odom) - 7, 13))


def same_message(encoded, msg):
    """``encoded`` is ``msg`` as rclpy serializes it (rclpy leaves the alignment padding
    uninitialised, so the bytes are compared through rclpy's own deserialization).
    """
    reference = serialize_message(msg)
    assert len(encoded) == len(reference)
    assert encoded[:4] == reference[:4]
    return deserialize_message(encoded, type(msg)) == deserialize_message(reference, type(msg))


def random_stamp(rng):
    """A stamp in seconds that survives the sec/nanosec split unchanged."""
    return rng.randrange(0, 10**5) + rng.randrange(0, 10**9) * 1e-9


@pytest.mark.parametrize('seed', range(20))
def test_encoded_agent_state_is_rclpys(seed):
    rng = random.Random(seed)
    m = random_state(rng)
    stamp = random_stamp(rng)
    m.header.stamp = to_time(stamp)
    encoded = encode_agent_state(stamp, m.header.frame_id, m.robot_id, m.name, m.tick, m.x,
                                 m.y, m.theta, m.v, m.w, m.radius, m.impersonated, m.sequence,
                                 bytes(m.tag))
    assert same_message(encoded, m)
    assert decode_agent_state(encoded) == decode_agent_state(serialize_message(m))


@pytest.mark.parametrize('seed', range(10))
def test_encoded_commands_are_rclpys_and_decode(seed):
    rng = random.Random(seed)
    stamp = random_stamp(rng)
    frame = rng.choice(['robot_0/base_link', 'b', 'robot_123/base_link', ''])
    right, left = rng.uniform(-9, 9), rng.uniform(-9, 9)
    sequence, tag = rng.randrange(0, 2**64), bytes(rng.randrange(256) for _ in range(16))
    m = WheelTorques(right=right, left=left, sequence=sequence)
    m.tag = list(tag)
    m.header.stamp, m.header.frame_id = to_time(stamp), frame
    assert same_message(encode_wheel_torques(stamp, frame, right, left, sequence, tag), m)
    d = decode_wheel_torques(serialize_message(m))
    assert d is not None
    assert (d.stamp, d.frame_id, d.right, d.left, d.sequence, d.tag, d.sec, d.nanosec) == (
        from_stamp(m.header.stamp), frame, right, left, sequence, tag, m.header.stamp.sec,
        m.header.stamp.nanosec)
    t = TwistStamped()
    t.header.stamp, t.header.frame_id = to_time(stamp), frame
    t.twist.linear.x, t.twist.angular.z = right, left
    assert same_message(encode_twist_stamped(stamp, frame, right, left), t)
    t.twist.linear.y, t.twist.angular.x = 1.5, -2.5    # every component is read
    d = decode_twist_stamped(serialize_message(t))
    assert d is not None
    assert (d.stamp, d.frame_id, d.twist) == (from_stamp(t.header.stamp), frame,
                                              (right, 1.5, 0.0, -2.5, 0.0, left))
    assert (d.sec, d.nanosec) == (t.header.stamp.sec, t.header.stamp.nanosec)


@pytest.mark.parametrize('seed', range(5))
def test_encoded_tags_are_rclpys_and_decode(seed):
    rng = random.Random(seed)
    stamp = random_stamp(rng)
    ids = [rng.randrange(0, 2**32) for _ in range(rng.randrange(0, 30))]
    tags = bytes(rng.randrange(256) for _ in range(16 * len(ids)))
    sequence = rng.randrange(0, 2**64)
    m = Tags(sequence=sequence, robot_ids=ids, tags=list(tags))
    m.header.stamp, m.header.frame_id = to_time(stamp), rng.choice(['world', 'w'])
    encoded = encode_tags(stamp, m.header.frame_id, sequence, ids, tags)
    assert same_message(encoded, m)
    d = decode_tags(serialize_message(m))
    assert d is not None and d == decode_tags(encoded)
    assert (d.sequence, d.robot_ids, d.tags) == (sequence, tuple(ids), tags)
    for k, i in enumerate(ids):
        if ids.index(i) == k:
            assert d.tag_of(i) == tags[16 * k:16 * k + 16]
    assert d.tag_of(2**33) is None
    assert d == _tags(_Reader(encoded, '<'))      # the fast path is the generic reader's
    # every truncation is malformed, and a tag count that does not match the robots
    assert all(decode_tags(encoded[:k]) is None for k in range(len(encoded)))
    m.tags = list(tags) + [0]
    assert decode_tags(serialize_message(m)) is None


@pytest.mark.parametrize('seed', range(10))
def test_encoded_odometry_is_rclpys(seed):
    rng = random.Random(seed)
    stamp = random_stamp(rng)
    m = Odometry()
    m.header.stamp, m.header.frame_id = to_time(stamp), rng.choice(['world', 'odom', 'w'])
    m.child_frame_id = rng.choice(['robot_0/base_link', 'b', 'robot_19/base_link'])
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, q.z, q.w = (rng.uniform(-5, 5) for _ in range(4))
    m.twist.twist.linear.x, m.twist.twist.angular.z = rng.uniform(-1, 1), rng.uniform(-9, 9)
    encoded = encode_odometry(stamp, m.header.frame_id, m.child_frame_id, p.x, p.y, q.z, q.w,
                              m.twist.twist.linear.x, m.twist.twist.angular.z)
    assert same_message(encoded, m)
    assert decode_odometry(encoded) == decode_odometry(serialize_message(m))


@pytest.mark.parametrize('seed', range(10))
def test_encoded_coverage_status_is_rclpys(seed):
    rng = random.Random(seed)
    stamp = random_stamp(rng)
    polygon = [(rng.uniform(0, 2), rng.uniform(0, 2)) for _ in range(rng.randrange(0, 12))]
    fields = dict(stamp=stamp, frame_id=rng.choice(['world', 'w', 'map_frame']),
                  robot_id=rng.randrange(0, 2**32), tick=rng.randrange(0, 2**64),
                  polygon=polygon, cell_mass=rng.random(), centroid=(rng.random(), rng.random()),
                  position_error=rng.random(), cell_cost=rng.random(),
                  neighbour_count=rng.randrange(0, 200), cell_exact=rng.random() < 0.5,
                  v_desired=rng.uniform(-1, 1), w_desired=rng.uniform(-9, 9),
                  repulsing_neighbours=rng.randrange(0, 20), compute_time=rng.random(),
                  rejected_messages=rng.randrange(0, 2**64),
                  braking=rng.choice(['', 'own odometry: x beyond the domain', 'ü']),
                  step_interval=rng.random(), max_neighbour_age=rng.random(),
                  density_stamp=rng.uniform(0, 1e4), density_changes=rng.randrange(0, 2**32),

                  impersonations=rng.randrange(0, 2**64),
                  suspect_robots=[rng.randrange(0, 2**32) for _ in range(rng.randrange(0, 4))],
                  rejected_unauthenticated=rng.randrange(0, 2**64),
                  rejected_implausible=rng.randrange(0, 2**64),
                  odometry_writers=rng.randrange(0, 5), sequence=rng.randrange(0, 2**64),
                  tag=bytes(rng.randrange(256) for _ in range(16)))
    m = CoverageStatus()
    m.header.stamp, m.header.frame_id = to_time(stamp), fields['frame_id']
    m.cell.points = [Point32(x=x, y=y, z=0.0) for x, y in polygon]
    m.centroid = Point(x=fields['centroid'][0], y=fields['centroid'][1], z=0.0)
    for name, value in fields.items():
        if name not in ('stamp', 'frame_id', 'polygon', 'centroid', 'tag'):
            setattr(m, name, value)
    m.tag = list(fields['tag'])
    encoded = encode_coverage_status(**fields)
    assert same_message(encoded, m)
    full = decode_status(encoded)
    assert full is not None
    cell = full.cell()
    assert (cell.stamp, cell.frame_id, cell.robot_id) == (from_stamp(to_time(stamp)),
                                                          fields['frame_id'], fields['robot_id'])
    reference = deserialize_message(serialize_message(m), CoverageStatus)
    assert cell.polygon == [(p.x, p.y) for p in reference.cell.points]
    assert cell.centroid == fields['centroid']
    assert (cell.tick, cell.position_error) == (reference.tick, reference.position_error)
    assert full == decode_status(serialize_message(m))
    assert full == _status(_Reader(encoded, '<'))   # the fast path is the generic reader's
    for name in ('cell_mass', 'cell_cost', 'neighbour_count', 'cell_exact', 'v_desired',
                 'w_desired', 'repulsing_neighbours', 'compute_time', 'rejected_messages',
                 'braking', 'step_interval', 'max_neighbour_age', 'impersonations',
                 'rejected_unauthenticated', 'rejected_implausible', 'odometry_writers',
                 'sequence'):
        assert getattr(full, name) == getattr(reference, name), name
    assert full.suspect_robots == tuple(fields['suspect_robots'])
    assert full.tag == fields['tag']
    assert (full.sec, full.nanosec) == (m.header.stamp.sec, m.header.stamp.nanosec)


def test_stamps_split_as_rclpy_time():
    for stamp in (0.0, 0.05, 12.35, 1e5 + 0.999999999):
        assert split_seconds(stamp) == (to_time(stamp).sec, to_time(stamp).nanosec)


def test_malformed_command_and_status_bytes_give_none():
    rng = random.Random(3)
    torque = encode_wheel_torques(1.0, 'robot_0/base_link', 0.5, -0.5)
    twist = encode_twist_stamped(1.0, 'robot_0/base_link', 0.5, -0.5)
    status = encode_coverage_status(
        stamp=1.0, frame_id='world', robot_id=0, tick=20, polygon=[(0, 0), (1, 0), (1, 1)],
        cell_mass=1.0, centroid=(0.5, 0.5), position_error=0.1, cell_cost=0.1,
        neighbour_count=3, cell_exact=True, v_desired=0.0, w_desired=0.0,
        repulsing_neighbours=0, compute_time=0.0, rejected_messages=0, braking='',
        step_interval=0.05, max_neighbour_age=0.0)
    for decode, good in ((decode_wheel_torques, torque), (decode_twist_stamped, twist)):
        assert decode(good) is not None
        assert all(decode(good[:k]) is None for k in range(len(good)))
    # the status is read whole (for its tag): every truncation is rejected; its robot id
    # (robot_id_of, what a display's inbox reads on arrival) is in bytes 24-27
    assert decode_status(status) is not None
    assert all(decode_status(status[:k]) is None for k in range(len(status)))
    assert robot_id_of(status) == 0 and robot_id_of(status[:28]) == 0
    assert all(robot_id_of(status[:k]) is None for k in range(28))
    # a vertex count beyond the bytes
    assert decode_status(status[:36] + (10**9).to_bytes(4, 'little') + status[40:]) is None
    assert robot_id_of(b'') is None and robot_id_of(b'\x01\x07\x00\x00' + status[4:]) is None
    for data in (b'', b'\x01\x07\x00\x00' + status[4:],
                 bytes(rng.randrange(256) for _ in range(120))):
        assert decode_status(data) is None
        assert decode_wheel_torques(data) is None
        assert decode_twist_stamped(data) is None


def _values(code, rng):
    """Random values for the struct ``code`` of a run's field ('6d', 'I?', '16s', ...)."""
    out = []
    for count, char in re.findall(r'(\d*)([a-zA-Z?])', code):
        if char == 's':
            out.append(rng.randbytes(int(count)))
            continue
        for _ in range(int(count or 1)):
            out.append({'d': lambda: rng.uniform(-1e6, 1e6), 'I': lambda: rng.randrange(2**32),
                        'Q': lambda: rng.randrange(2**64),
                        '?': lambda: rng.random() < 0.5}[char]())
    return out


@pytest.mark.parametrize('name', ['_RUN_STATUS_ID', '_RUN_STATUS_CELL', '_RUN_STATUS_COUNTS',
                                  '_RUN_STATUS_END', '_RUN_TORQUES'])
def test_a_run_of_fields_writes_what_the_fields_packed_one_by_one_write(name):
    # The encoders write runs of fixed fields in one pack (_Writer.run) whose layout holds the
    # alignment padding for where the run starts: from every offset modulo 8, the same bytes
    # (padding zero, which the tags cover) as one _Writer.pack per field.
    run, rng = getattr(wire, name), random.Random(name)
    for offset in range(16):
        fields = [(code, align, _values(code, rng)) for code, align in run]
        one, each = wire._Writer(), wire._Writer()
        for writer in (one, each):
            writer.pack(struct.Struct(f'<{offset}x'), 1)
        one.run(run, *(v for _, _, values in fields for v in values))
        for code, align, values in fields:
            each.pack(struct.Struct('<' + code), align, *values)
        assert one.data() == each.data() and one.pos == each.pos, (name, offset)
