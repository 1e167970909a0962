"""The CDR decoders of coverage_agents.wire against rclpy's own serialization."""

import math
import random

import pytest
from coverage_msgs.msg import AgentState
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message

from coverage_agents.ros_math import from_stamp
from coverage_agents.wire import decode_agent_state, decode_odometry


def random_state(rng):
    m = AgentState()
    m.header.stamp.sec = rng.randrange(0, 2**31)
    m.header.stamp.nanosec = rng.randrange(0, 10**9)
    m.header.frame_id = rng.choice(['world', 'w', 'map_frame_abc', ''])
    m.robot_id = rng.randrange(0, 2**32)
    m.name = rng.choice(['robot_0', 'robot_12345', 'r', 'ünïcode'])
    m.tick = rng.randrange(0, 2**64)
    m.x, m.y, m.theta, m.v, m.w, m.radius = (rng.uniform(-1e3, 1e3) for _ in range(6))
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
