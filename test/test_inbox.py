"""The inbox of the displays (coverage_agents.messages.inbox): each robot's newest message that
decodes and verifies, the ones passed over neither decoded nor checked; bounded. No ROS.
"""

from __future__ import annotations

from coverage_agents.messages.auth import Sequencer, Signer, Verifier, new_key
from coverage_agents.messages.inbox import MAX_ROBOTS, PER_ROBOT, Inbox
from coverage_agents.messages.wire import decode_agent_state, decode_status, robot_id_of

NOW = 1_700_000_000_000_000     # [us] the wall clock of sender and receiver


def _clock():
    return lambda: NOW


def status(sign, robot, tick, error=0.01):
    return sign.status(
        stamp=0.05 * tick, frame_id='world', robot_id=robot, tick=tick,
        polygon=[(0.1, 0.2), (1.0, 0.5), (0.7, 1.9)], cell_mass=1.5, centroid=(0.4, 0.6),
        position_error=error, cell_cost=0.2, neighbour_count=2, cell_exact=True,
        v_desired=0.1, w_desired=-0.3, repulsing_neighbours=0, compute_time=0.001,
        rejected_messages=0, braking='', step_interval=0.05, max_neighbour_age=0.0,
        impersonations=0, suspect_robots=(), rejected_unauthenticated=0,
        rejected_implausible=0, odometry_writers=1)


def test_each_robots_newest_authentic_status_is_taken_and_a_newer_forgery_refused():
    key = new_key('t', 0, 2)
    team = Signer(key, Sequencer(_clock()))
    other = Signer(new_key('x', 0, 2), Sequencer(_clock()))
    inbox = Inbox(decode_status, Verifier(key, clock=_clock()).status, 'coverage status',
                  team=3)
    for tick in (1, 2, 3):
        assert inbox.add(status(team, 0, tick)) is None
    assert inbox.add(status(team, 1, 1)) is None
    assert inbox.add(status(other, 0, 4, error=0.5)) is None    # newest, wrongly signed
    taken, refused = inbox.take()
    assert sorted((s.robot_id, s.tick) for s in taken) == [(0, 3), (1, 1)]
    assert refused == ['coverage status of robot 0: wrong tag']
    assert inbox.take() == ([], [])                               # emptied
    # Only the newest is checked: an unsigned one before it is passed over unread.
    inbox.add(status(Signer(None), 1, 2))
    inbox.add(status(team, 1, 3))
    taken, refused = inbox.take()
    assert [(s.robot_id, s.tick) for s in taken] == [(1, 3)] and refused == []
    # Bytes that no longer decode (kept by robot id, cut short after it): refused.
    inbox.add(status(team, 2, 1)[:60])
    assert inbox.take() == ([], ['malformed coverage status (60 bytes)'])


def test_the_inbox_is_bounded_and_drops_ids_outside_the_team_on_arrival():
    sign = Signer(None)
    inbox = Inbox(decode_status, None, 'coverage status', team=3)
    for tick in range(3 * PER_ROBOT):
        inbox.add(status(sign, 0, tick))
    assert len(inbox.kept[0]) == PER_ROBOT
    assert inbox.add(status(sign, 3, 1)) == 'coverage status of robot 3, outside the team of 3'
    assert inbox.add(b'\x00\x01\x00\x00') == 'malformed coverage status (4 bytes)'
    taken, refused = inbox.take()
    assert [(s.robot_id, s.tick) for s in taken] == [(0, 3 * PER_ROBOT - 1)] and not refused
    anyone = Inbox(decode_status, None, 'coverage status')      # team unknown
    for robot in range(MAX_ROBOTS):
        assert anyone.add(status(sign, robot, 1)) is None
    assert 'more than' in anyone.add(status(sign, MAX_ROBOTS, 1))
    assert len(anyone.kept) == MAX_ROBOTS


def test_states_go_through_the_same_inbox():
    key = new_key('t', 0, 19)
    sign = Signer(key, Sequencer(_clock()))
    data = sign.state(2.0, 'world', 7, 'robot_7', 40, 1.0, 1.5, 0.5, 0.1, 0.0, 0.13, False)
    assert robot_id_of(data) == 7
    assert robot_id_of(data[:10]) is None
    inbox = Inbox(decode_agent_state, Verifier(key, clock=_clock()).state, 'agent state')
    inbox.add(data)
    taken, refused = inbox.take()
    assert [(s.robot_id, s.x, s.y) for s in taken] == [(7, 1.0, 1.5)] and not refused
    inbox.add(data)                                               # the same state again
    assert inbox.take() == ([], ['agent state of robot 7: replayed'])
