"""Authenticated messages without ROS: the key file, tags over canonical bytes, the sequence
checks, tags of standard messages met by stamp, and what a receiver keeps of a robot whose
signed states come from two places (coverage_agents/messages/auth.py, core/neighbours.py)."""

from __future__ import annotations

import collections
import hashlib
import hmac
import math
import os
import random
import struct

import pytest

from coverage_agents.core.neighbours import PHANTOM_BASE, NeighbourTable
from coverage_agents.core.state import RobotState
from coverage_agents.messages import auth
from coverage_agents.messages.auth import (
    ODOMETRY,
    OUTSIDE_TEAM,
    REPLAYED,
    STALE,
    STATE,
    UNSIGNED,
    WRONG_TAG,
    KeyFileError,
    Sequencer,
    Signer,
    TaggedStream,
    Verifier,
    key_from_parameters,
    load_key,
    new_key,
    write_key,
)
from coverage_agents.messages.wire import (
    _Reader,
    _state,
    decode_agent_state,
    decode_odometry,
    decode_status,
    decode_tags,
    decode_twist_stamped,
    decode_wheel_torques,
    encode_odometry,
)
from coverage_agents.nodes.agent_neighbours import NeighbourIntake, neighbour_state
from coverage_agents.nodes.rejections import AUTH

NOW = 1_700_000_000_000_000     # [us] a receiver's wall clock


def clock(now=NOW):
    return lambda: now


def signer(key, start=NOW):
    return Signer(key, Sequencer(clock(start)))


def state(sign, robot=3, x=1.0, y=1.0, stamp=2.0, impersonated=False):
    return sign.state(stamp, 'world', robot, f'robot_{robot}', 40, x, y, 0.5, 0.1, 0.0, 0.13,
                      impersonated)


def test_a_key_file_is_written_for_its_owner_only_and_read_back(tmp_path):
    key = write_key(tmp_path / 'team.key', new_key('s3', 0, 19))
    mode = os.stat(tmp_path / 'team.key').st_mode & 0o777
    assert mode == 0o600
    again = load_key(tmp_path / 'team.key')
    assert (again.name, again.first, again.last, again.secret) == ('s3', 0, 19, key.secret)
    assert key.secret.hex() not in repr(again)                 # never in a log line
    with pytest.raises(KeyFileError, match='exists already'):
        write_key(tmp_path / 'team.key', new_key('s3', 0, 19))
    os.chmod(tmp_path / 'team.key', 0o644)
    with pytest.raises(KeyFileError, match='chmod 600'):
        load_key(tmp_path / 'team.key')
    bad = tmp_path / 'bad.key'
    fd = os.open(bad, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, b'name: x\nrobots: 0-3\nsecret: abcd\n')
    os.close(fd)
    with pytest.raises(KeyFileError, match='2 bytes'):
        load_key(bad)
    with pytest.raises(KeyFileError, match='No such file'):
        load_key(tmp_path / 'none.key')


def test_a_node_needs_a_key_or_authentication_off_explicitly(tmp_path):
    path = tmp_path / 'team.key'
    write_key(path, new_key('t', 0, 4))
    assert key_from_parameters(False, '') is None          # -p authentication:=off
    assert key_from_parameters(True, str(path), [0, 4]).last == 4
    with pytest.raises(ValueError, match='key_file is empty.*authentication:=off'):
        key_from_parameters(True, '')
    with pytest.raises(ValueError, match='robot 5 is not in the team'):
        key_from_parameters(True, str(path), [5])
    with pytest.raises(ValueError, match='authentication must be'):
        key_from_parameters('maybe', str(path))


def test_a_state_verifies_once_and_every_forgery_is_named():
    key, other = new_key('t', 0, 19), new_key('t', 0, 19)
    verifier = Verifier(key, clock=clock(NOW + 5_000_000))
    good = decode_agent_state(state(signer(key)))
    assert good.sequence == NOW and good.tag != bytes(16)
    assert verifier.state(good) is None
    assert verifier.state(good) == REPLAYED                      # the same message again
    assert verifier.state(decode_agent_state(state(Signer(None)))) == UNSIGNED
    assert verifier.state(decode_agent_state(state(signer(other, NOW + 1)))) == WRONG_TAG
    assert verifier.state(decode_agent_state(state(signer(key, NOW + 2), robot=25))) == \
        OUTSIDE_TEAM
    # a recording replayed a minute later: each sequence is newer than the last, but old
    assert verifier.state(decode_agent_state(state(signer(key, NOW - 60_000_000)))) == STALE
    # any field changed: the tag no longer verifies, over the fields or over the bytes
    raw = bytearray(state(signer(key, NOW + 3)))
    forged = decode_agent_state(bytes(raw))._replace(x=1.5)
    assert verifier.state(forged) == WRONG_TAG
    moved = bytearray(raw)
    moved[-24 - 8 * 7] ^= 0x10                   # a bit of x
    assert decode_agent_state(bytes(moved)).x != 1.0
    assert verifier.state(decode_agent_state(bytes(moved)), bytes(moved)) == WRONG_TAG
    assert verifier.state(decode_agent_state(bytes(raw)), bytes(raw)) is None


def test_the_check_over_the_received_bytes_is_the_check_of_the_fields_encoded():
    # Verifier.state(m, data) hashes a slice of the bytes received; without them it encodes the
    # fields again; check(STATE, ...) of those bytes is the general check. On a stream of
    # genuine, forged, replayed, stale and foreign states, some with a field's byte changed and
    # some with padding that is not zero, all three give the same answers in turn, and so does
    # Verifier.states of the stream cut in batches (a replay within one batch included).
    key, other = new_key('t', 0, 19), new_key('t', 0, 19)
    rng = random.Random(5)
    stream = []
    for k in range(300):
        robot = rng.choice([0, 3, 19, 20, 2**32 - 1])
        start = NOW + rng.choice([-70_000_000, -11_000_000, 0, 1, 2]) + k
        sign = rng.choice([signer(key, start), signer(other, start), Signer(None)])
        data = bytearray(sign.state(rng.uniform(0, 1e4), rng.choice(['world', 'w']), robot,
                                    f'robot_{robot}', rng.randrange(2**64),
                                    *(rng.uniform(-9, 9) for _ in range(6)),
                                    rng.random() < 0.5))
        change = rng.random()
        if change < 0.15:
            data[-24 - 7 - 8] ^= 1 << rng.randrange(8)     # a byte of the radius
        elif change < 0.3:
            data[-24 - rng.randrange(1, 8)] = 0xaa          # padding after impersonated
        stream.append(bytes(data))
        if rng.random() < 0.3:
            stream.append(stream[rng.randrange(len(stream))])   # a replay
    over_bytes, over_fields, general = (Verifier(key, clock=clock(NOW)) for _ in range(3))
    answers = []
    for data in stream:
        m = decode_agent_state(data)
        answers.append((over_bytes.state(m, data), over_fields.state(m), general.check(
            auth.STATE, m.robot_id, m.sequence, m.tag, auth.encoded_state(m)[4:-24])))
    assert all(a == b == c for a, b, c in answers)
    assert {a for a, _, _ in answers} == {None, UNSIGNED, WRONG_TAG, OUTSIDE_TEAM, STALE,
                                          REPLAYED}
    assert over_bytes.last == over_fields.last == general.last
    batched, cut, in_batches = Verifier(key, clock=clock(NOW)), 0, []
    while cut < len(stream):
        size = rng.randrange(1, 40)
        in_batches += batched.states([(decode_agent_state(data), data)
                                      for data in stream[cut:cut + size]])
        cut += size
    assert in_batches == [a for a, _, _ in answers]
    assert batched.last == general.last


def test_a_recording_of_an_earlier_run_is_refused_even_within_the_minute():
    key = new_key('t', 0, 19)
    recorded = decode_agent_state(state(signer(key, NOW)))
    later = NOW + 30_000_000            # the live run's receiver started 30 s after it
    assert Verifier(key, clock=clock(later)).state(recorded) == STALE
    # a robot's first state signed just before the receiver started is taken
    assert Verifier(key, clock=clock(NOW + 2_000_000)).state(recorded) is None


def test_the_tag_covers_the_fields_not_the_framing():
    """A big-endian sender (or one with other padding bytes) signs the same canonical bytes."""
    key = new_key('t', 0, 19)
    little = state(signer(key))
    msg = decode_agent_state(little)
    big = bytearray(b'\x00\x00\x00\x00')          # the same AgentState in big-endian CDR

    def pad(n):
        big.extend(b'\xaa' * ((-(len(big) - 4)) % n))    # not zero: padding is no field

    def text(s):
        pad(4)
        raw = s.encode() + b'\x00'
        big.extend(struct.pack('>I', len(raw)) + raw)

    big.extend(struct.pack('>iI', msg.sec, msg.nanosec))
    text(msg.frame_id)
    pad(4)
    big.extend(struct.pack('>I', msg.robot_id))
    text(msg.name)
    pad(8)
    big.extend(struct.pack('>Q6d?', msg.tick, msg.x, msg.y, msg.theta, msg.v, msg.w,
                           msg.radius, msg.impersonated))
    pad(8)
    big.extend(struct.pack('>Q', msg.sequence) + msg.tag)
    decoded = _state(_Reader(bytes(big), '>'))
    assert decoded == msg
    assert Verifier(key, clock=clock()).state(decoded, bytes(big)) is None
    assert Verifier(key, clock=clock()).state(decoded) is None
    # The same bytes marked little endian are no AgentState signed by the team.
    relabelled = b'\x00\x01' + bytes(big)[2:]
    wrong = decode_agent_state(relabelled)
    assert wrong is None or Verifier(key, clock=clock()).state(wrong, relabelled) == WRONG_TAG


def test_a_tag_is_keyed_blake2b_of_the_canonical_bytes_as_documented():
    """The tag, written out from the module docstring with the standard library's BLAKE2b (the
    key copies a BLAKE2b keyed once), for a signed state and for secrets of any usable length;
    the tags of version 1 (the fields packed) and of the first version (HMAC-SHA256) verify
    only where bags are read (legacy).
    """
    key = new_key('t', 0, 19)
    data = state(signer(key))
    msg = decode_agent_state(data)
    head = struct.pack('<IQ', msg.robot_id, msg.sequence)
    # version 2: the serialized message from the encapsulation header to the sequence
    assert data[-24:] == struct.pack('<Q', msg.sequence) + msg.tag
    assert msg.tag == hashlib.blake2b(auth.STATE + head + data[4:-24], key=key.secret,
                                      digest_size=16).digest()
    for size in (16, 32, 64):
        other = auth.TeamKey('t', 0, 19, os.urandom(size))
        for length in (0, 7, 64, 128, 1000):   # within, at and beyond BLAKE2b's block
            data = os.urandom(length)
            assert other.tag(auth.TORQUES, 3, 99, data) == hashlib.blake2b(
                auth.TORQUES + struct.pack('<IQ', 3, 99) + data, key=other.secret,
                digest_size=16).digest()
    for size in (0, 15, 65):   # no key (an unkeyed hash is no MAC), or more than BLAKE2b takes
        with pytest.raises(ValueError, match='16 to 64 bytes'):
            auth.TeamKey('t', 0, 19, os.urandom(size))

    def text(s):
        return struct.pack('<I', len(s.encode())) + s.encode()

    body = (struct.pack('<iI', msg.sec, msg.nanosec) + text(msg.frame_id) +
            struct.pack('<I', msg.robot_id) + text(msg.name) +
            struct.pack('<Q6d?', msg.tick, msg.x, msg.y, msg.theta, msg.v, msg.w, msg.radius,
                        msg.impersonated))
    assert body == auth.state_body_of(msg)
    # States signed as version 1 and as the first version did: refused live, taken from a bag.
    for tag in (hashlib.blake2b(auth.STATE_V1 + head + body, key=key.secret,
                                digest_size=16).digest(),
                hmac.digest(key.secret, auth.STATE_V1 + head + body, 'sha256')[:16]):
        old = msg._replace(tag=tag)
        assert Verifier(key, clock=clock()).state(old) == WRONG_TAG
        assert Verifier(key, clock=clock(), legacy=True).state(old) is None
        assert Verifier(key, clock=clock(), legacy=True).state(old._replace(x=0.0)) == \
            WRONG_TAG
        assert key.authentic(auth.STATE, msg.robot_id, old, legacy=True)
        assert not key.authentic(auth.STATE, msg.robot_id, old)
    assert not key.verifies(auth.STATE_V1, msg.robot_id, msg.sequence, old.tag, body)
    assert key.verifies(auth.STATE_V1, msg.robot_id, msg.sequence, old.tag, body, legacy=True)


def test_sequences_grow_across_a_restart_without_stored_state():
    wall = [NOW]
    first = Sequencer(lambda: wall[0])
    assert [first.next() for _ in range(3)] == [NOW, NOW + 1, NOW + 2]   # faster than the clock
    wall[0] += 1_000
    restarted = Sequencer(lambda: wall[0])      # a new process, its wall clock moved on
    assert restarted.next() > NOW + 2


def test_statuses_torques_and_odometry_tags_verify_and_forgeries_do_not():
    key = new_key('t', 0, 19)
    sign = signer(key)
    verifier = Verifier(key, clock=clock())
    status = sign.status(
        stamp=2.0, frame_id='world', robot_id=4, tick=40,
        polygon=[(0.1, 0.2), (1.0 / 3.0, 0.5), (0.7, 1.9)], cell_mass=1.5,
        centroid=(0.4, 0.6), position_error=0.01, cell_cost=0.2, neighbour_count=19,
        cell_exact=True, v_desired=0.1, w_desired=-0.3, repulsing_neighbours=1,
        compute_time=0.001, rejected_messages=3, braking='', step_interval=0.05,
        max_neighbour_age=0.0, density_stamp=1.5, density_changes=2, impersonations=0,
        suspect_robots=(5,), rejected_unauthenticated=2, rejected_implausible=1,
        odometry_writers=1)
    over_bytes = Verifier(key, clock=clock())
    assert over_bytes.status(decode_status(status), status) is None
    assert over_bytes.status(decode_status(status), status) == REPLAYED
    flipped = status[:-30] + bytes([status[-30] ^ 1]) + status[-29:]   # odometry_writers
    assert over_bytes.status(decode_status(flipped), flipped) == WRONG_TAG
    assert verifier.status(decode_status(status)) is None
    assert verifier.status(decode_status(status)) == REPLAYED
    assert verifier.status(decode_status(status)._replace(suspect_robots=())) == WRONG_TAG
    # the tag covers the density the step used
    assert verifier.status(decode_status(status)._replace(density_changes=3)) == WRONG_TAG
    assert verifier.status(decode_status(status)._replace(density_stamp=1.0)) == WRONG_TAG
    assert verifier.status(decode_status(status)._replace(sequence=NOW + 99)) == WRONG_TAG
    torque_bytes = sign.torques(4, 2.0, 'robot_4/base_link', 0.5, -0.5)
    torques = decode_wheel_torques(torque_bytes)
    assert Verifier(key, clock=clock()).torques(4, torques, torque_bytes) is None
    assert Verifier(key, clock=clock()).torques(5, torques, torque_bytes) == WRONG_TAG
    assert verifier.torques(4, torques) is None
    assert verifier.torques(5, torques) == WRONG_TAG              # another robot's topic
    odom = decode_odometry(encode_odometry(2.0, 'world', 'robot_4/base_link', 1.0, 1.0, 0.0,
                                           1.0, 0.1, 0.0))
    tags = decode_tags(sign.odometry_tags(2.0, 'world', [(4, auth.odometry_body_of(odom))]))
    body = auth.odometry_body_of(odom)
    assert verifier.check(ODOMETRY, 4, tags.sequence, tags.tag_of(4), body) is None
    moved = auth.odometry_body_of(odom._replace(values=(1.5,) + odom.values[1:]))
    assert verifier.check(ODOMETRY, 4, tags.sequence + 1, tags.tag_of(4), moved) == WRONG_TAG
    twist, twist_tags = sign.twist(4, 2.0, 'robot_4/base_link', 0.2, 0.0)
    t, tt = decode_twist_stamped(twist), decode_tags(twist_tags)
    assert verifier.check(auth.TWIST, 4, tt.sequence, tt.tag_of(4), auth.twist_body_of(t)) is None


def density(mean_x=0.5, frame='world'):
    """A coverage_msgs/Density's fields as an object (what rclpy and rosbags both give)."""
    from types import SimpleNamespace as N
    comp = N(weight=1.0, mean=N(x=mean_x, y=0.5, z=0.0), covariance=[0.04, 0.01, 0.01, 0.04],
             velocity=N(x=0.0, y=0.05, z=0.0))
    return N(header=N(stamp=N(sec=3, nanosec=500_000_000), frame_id=frame),
             normalization='paper', constant=0.0, components=[comp], sequence=0,
             tag=bytes(16))


def test_a_density_moves_the_swarm_only_when_the_operator_signed_it():
    key = new_key('t', 0, 19)
    signed = signer(key).density(density())
    assert Verifier(key, clock=clock()).density(density()) == UNSIGNED
    verifier = Verifier(key, clock=clock())
    assert verifier.density(signed) is None
    assert verifier.density(signed) == REPLAYED
    for field, value in (('constant', 0.1), ('normalization', 'pdf')):
        forged = signer(key, NOW + 5).density(density())
        setattr(forged, field, value)
        assert Verifier(key, clock=clock()).density(forged) == WRONG_TAG, field
    moved = signer(key, NOW + 5).density(density())
    moved.components[0].mean.x = 1.5
    assert Verifier(key, clock=clock()).density(moved) == WRONG_TAG
    moved.components[0].mean.x = 0.5
    moved.components[0].velocity.z = 0.1
    assert Verifier(key, clock=clock()).density(moved) == WRONG_TAG
    assert Verifier(key, clock=clock()).density(
        signer(new_key('other', 0, 19)).density(density())) == WRONG_TAG
    # A density signed an hour before a reader started (it stays in force, and a reader that
    # joins late gets it from the topic's history): taken, where a state would be stale.
    old = signer(key, NOW - 3_600_000_000).density(density())
    assert Verifier(key, clock=clock()).density(old) is None
    old_state = decode_agent_state(state(signer(key, NOW - 3_600_000_000)))
    assert Verifier(key, clock=clock()).state(old_state) == STALE
    # Not a tag a robot's message could carry: the operator's id and its own kind.
    assert not auth.TeamKey.in_team(key, auth.OPERATOR_ID)
    assert Verifier(key, clock=clock()).check(
        auth.STATE, auth.OPERATOR_ID, signed.sequence, bytes(signed.tag),
        auth.density_body(signed)) == OUTSIDE_TEAM


def test_standard_messages_are_taken_only_with_their_tag_in_either_order():
    key = new_key('t', 0, 19)
    sign = signer(key)
    stream = TaggedStream(Verifier(key, clock=clock()), ODOMETRY, 4)

    def odom(x, stamp):
        m = decode_odometry(encode_odometry(stamp, 'world', 'robot_4/base_link', x, 1.0, 0.0,
                                            1.0, 0.0, 0.0))
        return m, auth.odometry_body_of(m)

    def tag(m, body):
        tags = decode_tags(sign.odometry_tags(m.stamp, 'world', [(4, body)]))
        return (tags.sec, tags.nanosec), tags.sequence, tags.tag_of(4)

    real, real_body = odom(1.0, 0.05)
    fake, fake_body = odom(0.1, 0.05)             # a second writer, the same stamp
    stamp = (real.sec, real.nanosec)
    assert stream.message(stamp, fake_body, 'fake') == []          # waits for a tag
    assert stream.message(stamp, real_body, 'real') == []
    decided = stream.tags(*tag(real, real_body))
    assert decided == [('real', None), ('fake', 'no valid tag (another writer)')]
    assert stream.message(stamp, fake_body, 'late') == [
        ('late', 'a second message for a stamp already taken')]
    # the tag first, then the message
    nxt, nxt_body = odom(1.01, 0.1)
    assert stream.tags(*tag(nxt, nxt_body)) == []
    assert stream.message((nxt.sec, nxt.nanosec), nxt_body, 'next') == [('next', None)]
    # a message whose tag never comes is given up once a newer one is taken
    lone, lone_body = odom(0.3, 0.15)
    assert stream.message((lone.sec, lone.nanosec), lone_body, 'lone') == []
    assert stream.forget_before((lone.sec, lone.nanosec + 1)) == [('lone', 'no valid tag')]
    # a flood is bounded
    for k in range(40):
        stream.message((100 + k, 0), b'junk', k)
    assert len(stream.candidates) <= stream.depth


def robot(robot_id, x, y, stamp):
    return RobotState(robot_id, x, y, 0.0, 0.0, 0.0, 0.13, stamp)


def test_a_state_faster_than_the_robot_can_move_is_refused_but_kept_as_an_obstacle():
    table = NeighbourTable(20.0, 0.5, speed_limit=0.2)
    table.newest_odometry = 1.0
    assert table.admit(robot(5, 1.0, 1.0, 1.0)) == (20, '', '')
    assert table.admit(robot(5, 1.005, 1.0, 1.05))[0] == 21       # 0.1 m/s: plausible
    # the ghost in a corner, correctly signed, stamped a little ahead
    tick, why, kind = table.admit(robot(5, 0.05, 0.05, 1.1))
    assert tick is None and kind == 'implausible' and 'faster than its speed limit' in why
    assert table.states[5].x == 1.005                             # robot 5 is where it was
    assert table.suspects() == [5]
    ids = sorted(s.robot_id for s in table.snapshot())
    assert ids == [5, PHANTOM_BASE + 5]                           # both positions, as obstacles
    # the ghost keeps publishing: its phantom follows it, robot 5's own states go on
    table.admit(robot(5, 0.05, 0.05, 1.15))
    assert table.admit(robot(5, 1.01, 1.0, 1.1))[0] == 22
    assert len(table.phantoms) == 1 and table.phantoms[PHANTOM_BASE + 5].stamp == 1.15
    # a replayed state of a suspect robot is an obstacle too; of another robot, refused
    assert table.admit(robot(5, 1.5, 1.5, 1.0), replayed=True)[0] is None
    assert len(table.phantoms) == 2
    assert table.admit(robot(6, 1.5, 1.5, 1.0), replayed=True) == (
        None, 'replayed agent state of robot 6', '')
    # suspicion fades SUSPECT_MEMORY after the last evidence
    table.newest_odometry = 1.15 + 5.01
    assert table.suspects() == []


def test_of_a_suspect_robot_two_signers_within_the_speed_bound_both_stay_obstacles():
    table = NeighbourTable(20.0, 0.5, speed_limit=0.2)
    table.newest_odometry = 1.0
    table.admit(robot(5, 1.0, 1.0, 1.0))
    table.admit(robot(5, 1.06, 1.0, 1.05))        # a jump of 6 cm: plausible, not suspect
    assert not table.phantoms
    table.mark_suspect(5, 1.05)                   # it says another process signs its id
    table.admit(robot(5, 1.0, 1.0, 1.1))          # back: the other signer's
    assert table.states[5].x == 1.0
    assert [(s.x, s.obstacle) for s in table.phantoms.values()] == [(1.06, True)]


def test_a_state_stamped_far_ahead_buys_no_time_to_move_in():
    table = NeighbourTable(20.0, 0.5, speed_limit=0.2)
    table.newest_odometry = 1.0
    table.admit(robot(5, 1.0, 1.0, 1.0))
    # 4 s ahead, 0.6 m away: at 0.2 m/s it would be plausible if the stamp were believed
    assert table.admit(robot(5, 1.6, 1.0, 5.0))[2] == 'implausible'


def test_with_noisy_measurements_a_correction_of_an_estimate_is_not_taken_for_a_jump():
    from coverage_agents.core.config import agent_config
    from coverage_agents.core.validation import MOTION_SLACK, NOISE_SIGMAS

    exact = agent_config({'robot_id': 0})
    noisy = agent_config({'robot_id': 0, 'position_noise': 0.01})
    assert exact.motion_slack == MOTION_SLACK
    assert noisy.motion_slack == pytest.approx(MOTION_SLACK + NOISE_SIGMAS * 0.01)
    # a robot at rest whose estimate is corrected by 8 cm between two of its states
    for config, kind in ((exact, 'implausible'), (noisy, '')):
        table = NeighbourTable(20.0, 0.5, speed_limit=0.2, slack=config.motion_slack)
        table.newest_odometry = 1.0
        table.admit(robot(5, 1.0, 1.0, 1.0))
        assert table.admit(robot(5, 1.08, 1.0, 1.0001))[2] == kind
        # a ghost in a corner is a jump whatever the noise
        assert table.admit(robot(5, 0.05, 0.05, 1.05))[2] == 'implausible'


def test_without_suspects_the_table_keeps_the_newest_state_as_it_always_did():
    table = NeighbourTable(20.0, 0.5, speed_limit=0.2)
    table.newest_odometry = 2.0
    for k in range(40):
        assert table.admit(robot(k % 4, 0.5 + 0.01 * (k // 4), 1.0, 0.05 * (k // 4)))[0] == \
            k // 4
    assert table.admit(robot(1, 0.5, 1.0, 0.0)) == (
        None, 'agent state of robot 1 older than the one known', 'input')
    assert not table.phantoms and table.suspects() == []
    assert table.snapshot() is table.snapshot()


def test_a_phantom_is_kept_clear_of_but_cuts_no_cell():
    from coverage_agents.core.agent_core import AgentCore
    from coverage_sim import ROOT
    from coverage_sim.world.scenario import load_scenario
    config = load_scenario(ROOT / 'config' / 'scenarios' / 's3_bimodal.yaml').agent(0)
    own = RobotState(0, 1.0, 1.0, 0.0, radius=0.13, stamp=1.0)
    other = RobotState(1, 1.6, 1.0, 0.0, radius=0.13, stamp=1.0)
    phantom = RobotState(PHANTOM_BASE + 1, 1.25, 1.0, 0.0, radius=0.13, stamp=1.0,
                         obstacle=True)
    alone = AgentCore(config).step(own, [other])
    beside = AgentCore(config).step(own, [other, phantom])
    assert beside.cell.polygon == alone.cell.polygon          # no generator of the cell
    assert (alone.repulsing, beside.repulsing) == (0, 1)     # but repulsing: kept clear of


class _Intake(NeighbourIntake):
    """An agent's intake of states without its node: what it rejects is listed."""

    def __init__(self, key, robot_id=3):
        self.robot_id = robot_id
        self.verifier = Verifier(key, clock=clock(NOW + 1_000_000))
        self.table = NeighbourTable(20.0, 0.5, speed_limit=0.2)
        self.own_published = collections.OrderedDict()
        self.impersonations = 0
        self.impersonated_at = -math.inf
        self.first_odom_stamp = 1.0
        self.last_odom_stamp = 2.0
        self.own = RobotState(robot_id, 1.0, 1.0, 0.5, radius=0.13, stamp=2.0)
        self.rejected = []

    def reject(self, why, kind='invalid'):
        self.rejected.append((why, kind))


def test_an_own_echo_is_passed_over_unread_and_a_replay_of_an_older_one_stays_replayed():
    """The states an agent sent come back on the states topic: one equal to what it sent is
    not decoded nor checked (read_states), and the verifier takes the sent one's sequence as
    the last accepted of this robot, so a replay of an older own state is REPLAYED (refused
    as such), not taken for an impostor as a first-seen state would be.
    """
    key = new_key('t', 0, 19)
    intake = _Intake(key)
    intake.own_sent = collections.OrderedDict()
    intake.unread, intake.peeked, intake.reading = [], set(), False
    sign = signer(key)
    older = state(sign, x=1.0, y=1.0, stamp=1.5)       # sent long ago: out of own_published
    sent = state(sign, x=1.0, y=1.0, stamp=2.0)
    intake.remember_own(2.0, intake.own, sent, sign.sequencer.last)
    read = []
    intake.keep_state = lambda msg, verdict: read.append((msg, verdict))
    intake.unread = [sent, older]
    intake.read_states()
    assert [m.stamp for m, _ in read] == [1.5]          # the echo was passed over
    (msg, verdict), = read
    assert verdict == (None, True)                      # checked, a replay: kept as such
    assert intake.own_state(neighbour_state(msg), verdict[1]) is None
    assert intake.impersonations == 0
    assert intake.rejected == [("replayed agent state with this robot's id 3", AUTH)]
    # the verifier never goes back: an older sequence reported as sent changes nothing
    intake.verifier.sent(STATE, 3, 5)
    assert intake.verifier.last[(STATE, 3)] == sign.sequencer.last


def test_an_impostor_of_this_robot_is_an_obstacle_unless_it_claims_its_own_disk():
    """A correctly signed state with this robot's id that it did not send is an
    impersonation whatever it claims; its position is kept as an obstacle (a second robot
    may be run with this id) unless it lies within this robot's own disk, where no second
    body can be. Its own echo is neither.
    """
    key = new_key('t', 0, 19)
    intake = _Intake(key)
    sign = signer(key)
    intake.remember_own(2.0, intake.own)
    intake.own_state(neighbour_state(decode_agent_state(state(sign, x=1.0, y=1.0))))
    assert intake.impersonations == 0 and not intake.rejected          # its own echo
    # within its own disk (5 cm from its centre, radius 0.13 m): impersonated, no obstacle
    inside = decode_agent_state(state(sign, x=1.05, y=1.0, stamp=2.05))
    intake.own_state(neighbour_state(inside))
    assert intake.impersonations == 1 and intake.impersonated()
    assert [kind for _, kind in intake.rejected] == ['impersonation']
    assert not intake.table.phantoms and intake.table.suspects() == [3]
    # beyond it (the two disks do not overlap): the same, and kept clear of
    beyond = decode_agent_state(state(sign, x=1.5, y=1.0, stamp=2.1))
    intake.own_state(neighbour_state(beyond))
    assert intake.impersonations == 2
    assert [(s.x, s.y) for s in intake.table.phantoms.values()] == [(1.5, 1.0)]
