"""Event-triggered broadcasts of a robot's state (core, no ROS)."""

import math

from coverage_agents.core.broadcast import Broadcaster, BroadcastPolicy, drift
from coverage_agents.core.state import RobotState

POLICY = BroadcastPolicy(position=0.002, heading=0.02, speed=0.01, yaw_rate=0.05,
                         heartbeat=0.25)


def run(states, policy=POLICY):
    b = Broadcaster(policy)
    sent = []
    for s in states:
        if b.due(s):
            b.sent(b.message(s))
            sent.append(round(s.stamp * 20))
    return sent, b


def test_a_zero_threshold_broadcasts_every_tick():
    states = [RobotState(1, 0.5, 0.5, 0.0, 0.0, 0.0, 0.1, k / 20) for k in range(10)]
    assert run(states, BroadcastPolicy())[0] == list(range(10))


def test_a_robot_at_rest_is_silent_but_for_its_heartbeat():
    states = [RobotState(1, 0.5, 0.5, 0.3, 0.0, 0.0, 0.1, k / 20) for k in range(21)]
    sent, b = run(states)
    assert sent == [0, 5, 10, 15, 20]              # every heartbeat (0.25 s), nothing else
    assert b.skipped_count == 16 and b.sent_count == 5


def test_a_steady_arc_is_what_the_team_predicts_a_turn_is_not():
    v, w = 0.2, 1.0

    def on_arc(t, theta0=0.0):
        th = theta0 + w * t
        return RobotState(1, 0.5 + v / w * (math.sin(th) - math.sin(theta0)),
                          0.5 - v / w * (math.cos(th) - math.cos(theta0)), th, v, w, 0.1, t)

    steady = [on_arc(k / 20) for k in range(5)]
    assert run(steady)[0] == [0]                    # the prediction is exact along the arc
    # It stops turning at tick 2: the yaw rate and soon the heading drift, it broadcasts.
    turned = steady[:2] + [RobotState(1, s.x, s.y, s.theta, v, 0.0, 0.1, s.stamp)
                           for s in steady[2:]]
    assert run(turned)[0][:2] == [0, 2]


def test_a_drift_beyond_a_threshold_is_due_and_a_non_finite_state_always():
    last = RobotState(1, 0.5, 0.5, 0.0, 0.0, 0.0, 0.1, 0.0)
    nudged = RobotState(1, 0.503, 0.5, 0.0, 0.0, 0.0, 0.1, 0.05)
    assert drift(last, nudged)[0] > POLICY.position
    b = Broadcaster(POLICY)
    b.sent(last)
    assert b.due(nudged)
    assert not b.due(RobotState(1, 0.501, 0.5, 0.0, 0.0, 0.0, 0.1, 0.05))
    assert b.due(RobotState(1, math.nan, 0.5, 0.0, 0.0, 0.0, 0.1, 0.05))
    assert b.due(RobotState(1, 0.5, 0.5, 0.0, 0.0, 0.0, 0.1, -1.0))   # a clock that went back


def test_a_creeping_robot_is_told_still_and_told_again_when_it_has_crept_too_far():
    # 5 mm/s, below the speed threshold: the team predicts it still (its cells stay the same
    # between broadcasts) and hears of it again once it is 2 mm off.
    states = [RobotState(1, 0.5 + 0.005 * k / 20, 0.5, 0.0, 0.005, 0.0, 0.1, k / 20)
              for k in range(12)]
    b = Broadcaster(POLICY)
    told = []
    for s in states:
        if b.due(s):
            m = b.message(s)
            b.sent(m)
            told.append(m)
    assert [round(m.stamp * 20) for m in told] == [0, 5, 10]   # 2 mm takes 8 ticks: heartbeat
    assert all(m.v == 0.0 and m.w == 0.0 for m in told)
    fast = RobotState(1, 0.5, 0.5, 0.0, 0.05, 0.0, 0.1, 0.0)
    assert b.message(fast) is fast                              # beyond it: as it is
    assert Broadcaster(BroadcastPolicy()).message(states[1]) is states[1]   # every tick: as is
