"""Authenticated messages: the team's key, the sequence and tag a sender puts on every message
it signs, and the one verification every receiver calls before any other use of a message
(agents, containers, the simulator, the visualizer, the runner's progress line, the analysis
of a bag). No rclpy: mypy strict, unit-tested without a ROS graph.

The model is MAVLink 2's message signing: one secret shared by the team, a per-sender
sequence that only grows (like MAVLink's timestamp it is the sender's wall clock, in
microseconds here, so it keeps growing across a restart without stored state), and a
message authentication code over the message. A tag is the keyed BLAKE2b (RFC 7693) with a
digest of TAG_BYTES bytes

    BLAKE2b-128(key = secret; kind || robot id (u32) || sequence (u64) || canonical body)

where ``kind`` names the message type and the version of its canonical body. The canonical
body says what the message says, not how a sender framed it:

- AgentState, CoverageStatus and WheelTorques, which end with their sequence and tag
  (version 2): the message's little-endian CDR serialization as
  :mod:`coverage_agents.messages.wire` writes it (padding zero), from the end of the 4-byte
  encapsulation header to the sequence (the last wire.SIGNATURE_BYTES bytes excluded). A
  sender signs the bytes it sends, and a receiver of a sender like ours hashes a slice of
  the bytes it received: no field is packed twice. A message framed otherwise (big endian,
  padding not zero) is verified over its fields encoded so (:meth:`TeamKey.authentic`).
- nav_msgs/Odometry, geometry_msgs/PoseStamped and TwistStamped (tagged in a
  coverage_msgs/Tags beside them) and coverage_msgs/Density (version 1): the fields packed
  little-endian without alignment padding, strings as a u32 byte count and their UTF-8
  bytes (no NUL) (:func:`odometry_body` and its kin).

Keyed BLAKE2b is a MAC in itself (no HMAC construction is needed around it) and costs one
hash where HMAC-SHA256, which MAVLink uses, costs two and twice the Python calls: 1.9 us a tag
instead of 3.4, at 20 checks an agent makes a tick. Bags recorded with earlier tags are still
read (``legacy=True``, the analysis of a bag): the version-1 bodies of the three messages
above (:func:`state_body` and its kin, kinds STATE_V1 ...), and the HMAC-SHA256 tags of the
first version (the first TAG_BYTES bytes of HMAC-SHA256(secret, the version-1 bytes)); live
receivers take only the current tags.

A receiver rejects (:class:`Verifier`) a message that is unsigned, whose tag does not
verify, whose robot is outside the key's team, whose sequence is further than
SEQUENCE_WINDOW_US from the receiver's clock (a replay of an old recording, or a sender far
ahead), or, for the first one of a robot, signed well before the receiver started (a
recording of an earlier run), or not newer than the last one it accepted of that robot and
kind (a replay).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

from coverage_agents.messages.ros_math import split_seconds
from coverage_agents.messages.wire import (
    LITTLE_ENDIAN,
    SIGNATURE_BYTES,
    OdometryFields,
    StateFields,
    StatusFields,
    TorqueFields,
    TwistFields,
    encode_agent_state,
    encode_coverage_status,
    encode_tags,
    encode_twist_stamped,
    encode_wheel_torques,
)

#: Bytes of the secret of a key file (a BLAKE2b key has at most 64; a TeamKey takes 16-64).
KEY_BYTES = 32
#: Bytes of a tag: a BLAKE2b digest of 128 bits (MAVLink 2 keeps 48 of HMAC-SHA256's).
TAG_BYTES = 16
ZERO_TAG = bytes(TAG_BYTES)
#: A sequence more than this [us] behind or ahead of the receiver's wall clock is rejected:
#: a replay of an old recording, or a sender whose clock is far off (MAVLink 2 rejects a
#: stream first seen more than a minute behind). Hosts' clocks must agree within it (NTP does).
SEQUENCE_WINDOW_US = 60_000_000
#: The first message of a robot a receiver takes must be signed at most this long [us] before
#: the receiver started: a recording of an earlier run replayed into this one is refused even
#: when it was made less than a minute ago. (A late joiner refuses the transient-local history
#: of the writers for it and takes their next messages; the processes of a run start before
#: any state is sent.)
FIRST_SEEN_GRACE_US = 10_000_000

#: The message kinds, each with the version of its canonical body (NUL-terminated: no kind
#: is a prefix of another).
STATE = b'coverage_msgs/AgentState/2\x00'
STATUS = b'coverage_msgs/CoverageStatus/2\x00'
TORQUES = b'coverage_msgs/WheelTorques/2\x00'
#: The version-1 kinds of the same messages (their fields packed: bags recorded with them).
STATE_V1 = b'coverage_msgs/AgentState/1\x00'
STATUS_V1 = b'coverage_msgs/CoverageStatus/1\x00'
TORQUES_V1 = b'coverage_msgs/WheelTorques/1\x00'
TWIST = b'geometry_msgs/TwistStamped/1\x00'
ODOMETRY = b'nav_msgs/Odometry/1\x00'
POSE = b'geometry_msgs/PoseStamped/1\x00'
DENSITY = b'coverage_msgs/Density/1\x00'
#: The sender id a density is signed for: the operator's, no robot's (outside every team).
OPERATOR_ID = 0xFFFFFFFF
#: The kinds the operator signs (for OPERATOR_ID): each stays in force however long ago it
#: was signed, so neither the sequence window nor the first-seen rule applies to them.
OPERATOR_KINDS = frozenset({DENSITY})

#: The reasons of a rejection (counted by reason in the analysis of a bag).
UNSIGNED = 'unsigned'
WRONG_TAG = 'wrong tag'
OUTSIDE_TEAM = 'outside the team'
STALE = 'stale sequence'
REPLAYED = 'replayed'
REASONS = (UNSIGNED, WRONG_TAG, OUTSIDE_TEAM, STALE, REPLAYED)

#: Parameters of every node that verifies or signs: name -> (default, description).
AUTH_PARAMETERS = {
    'authentication': (True, 'true (on): sign what this node sends and take only what the '
                             'team signed (key_file); false (off): neither, any process on the '
                             'domain can steer the swarm (asked for explicitly, logged '
                             'loudly).'),
    'key_file': ('', "Path of the team's key file (coverage keys --out FILE), mode 0600; "
                     'the key itself never goes in a parameter.'),
}

_HEAD = struct.Struct('<IQ')         # robot id, sequence
_STAMP = struct.Struct('<iI')        # sec, nanosec
_U32 = struct.Struct('<I')
_STATE_TAIL = struct.Struct('<Q6d?')
_STATE_HEAD = struct.Struct(f'<{len(STATE)}sIQ')   # kind, robot id, sequence
_TORQUES = struct.Struct('<2d')
_SIX = struct.Struct('<6d')
_ODOMETRY = struct.Struct('<13d')
_POSE = struct.Struct('<7d')
_STATUS_A = struct.Struct('<6d')     # mass, centroid x y z, position error, cost
_STATUS_B = struct.Struct('<I?2dIdQ')  # neighbours, exact, v_d, w_d, repulsing, time, rejected
_STATUS_C = struct.Struct('<2d')     # step interval, neighbour age
_DENSITY = struct.Struct('<dI')      # density stamp, density changes
_U64 = struct.Struct('<Q')           # impersonations
_STATUS_D = struct.Struct('<QQI')    # rejected unauthenticated, implausible, odometry writers
_COMPONENT = struct.Struct('<11d')   # weight, mean x y z, covariance (4), velocity x y z


class KeyFileError(ValueError):
    """A key file that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class TeamKey:
    """The secret of a team and the robots it covers (ids ``first`` .. ``last``).

    ``secret`` is left out of repr (a key must not end up in a log).
    """

    name: str
    first: int
    last: int
    secret: bytes = field(repr=False)
    path: str = ''
    #: BLAKE2b already keyed with the secret: a tag is a copy of it, one update and its
    #: digest (the key block is not hashed again for every message; test_auth checks it
    #: against hashlib.blake2b with the key).
    _mac: hashlib.blake2b = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 16 <= len(self.secret) <= 64:
            raise ValueError(f'a team secret has 16 to 64 bytes (BLAKE2b keys), not '
                             f'{len(self.secret)}')
        object.__setattr__(self, '_mac', hashlib.blake2b(key=self.secret,
                                                         digest_size=TAG_BYTES))

    def in_team(self, robot_id: int) -> bool:
        """True when ``robot_id`` is one of the key's team."""
        return self.first <= robot_id <= self.last

    def tag(self, kind: bytes, robot_id: int, sequence: int, body: bytes | memoryview) -> bytes:
        """The tag of a message of ``kind`` sent by robot ``robot_id`` (module docstring):
        BLAKE2b-128 keyed with the secret, of kind || id || sequence || body.
        """
        mac = self._mac.copy()
        mac.update(kind + _HEAD.pack(robot_id, sequence) + body)
        return mac.digest()

    def serialized_tag(self, kind: bytes, robot_id: int, sequence: int, data: bytes) -> bytes:
        """The tag of a serialized AgentState, CoverageStatus or WheelTorques of ``kind``
        (version 2, module docstring): over ``data`` from the end of its encapsulation header
        to its sequence.
        """
        return self.tag(kind, robot_id, sequence, memoryview(data)[4:-SIGNATURE_BYTES])

    def authentic(self, kind: bytes, robot_id: int, m: Any, data: bytes | None = None,
                  legacy: bool = False) -> bool:
        """True when the tag of ``m``, the decoded fields of an AgentState, CoverageStatus or
        WheelTorques (``kind`` STATE, STATUS or TORQUES) of robot ``robot_id``, verifies: over
        ``data``, the bytes ``m`` was decoded from, when they are given and little endian;
        else, or when that fails, over ``m`` encoded as wire encodes it (a sender that framed
        it otherwise); with ``legacy`` also a version-1 or first-version tag (old bags). No
        sequence check (that is :class:`Verifier`'s).
        """
        if data is not None and data[:2] == LITTLE_ENDIAN and hmac.compare_digest(
                self.serialized_tag(kind, robot_id, m.sequence, data), m.tag):
            return True
        return self.authentic_as_encoded(kind, robot_id, m, data, legacy)

    def authentic_as_encoded(self, kind: bytes, robot_id: int, m: Any, data: bytes | None,
                             legacy: bool = False) -> bool:
        """The rest of :meth:`authentic` once the tag over ``data`` did not verify (or there
        were no little-endian bytes): over ``m`` encoded as wire encodes it, unless that is
        ``data`` itself, and with ``legacy`` the earlier versions' tags.
        """
        sequence, tag = m.sequence, m.tag
        encoded, old_kind, old_body = _SIGNED[kind]
        canonical = encoded(m)
        if canonical != data and hmac.compare_digest(
                self.serialized_tag(kind, robot_id, sequence, canonical), tag):
            return True
        return legacy and self.verifies(old_kind, robot_id, sequence, tag, old_body(m),
                                        legacy=True)

    def legacy_tag(self, kind: bytes, robot_id: int, sequence: int, body: bytes) -> bytes:
        """The tag of the first version (bags recorded with it): the first TAG_BYTES bytes of
        HMAC-SHA256(secret, kind || id || sequence || body).
        """
        message = kind + _HEAD.pack(robot_id, sequence) + body
        return hmac.digest(self.secret, message, 'sha256')[:TAG_BYTES]

    def verifies(self, kind: bytes, robot_id: int, sequence: int, tag: bytes,
                 body: bytes, legacy: bool = False) -> bool:
        """True when ``tag`` is the tag of that message (compared in constant time), or with
        ``legacy`` its tag of the first version; no sequence check (that is
        :class:`Verifier`'s).
        """
        return hmac.compare_digest(self.tag(kind, robot_id, sequence, body), tag) or \
            (legacy and hmac.compare_digest(
                self.legacy_tag(kind, robot_id, sequence, body), tag))

    def team_text(self) -> str:
        """The team as people write it: robots 0..19."""
        return f'robots {self.first}..{self.last}'


def new_key(name: str, first: int, last: int) -> TeamKey:
    """A fresh random key (os.urandom) for the robots ``first`` .. ``last``."""
    if not 0 <= first <= last < 2**32:
        raise KeyFileError(f'a team is robots first..last with 0 <= first <= last < 2^32, got '
                           f'{first}..{last}')
    return TeamKey(name=name or 'team', first=first, last=last,
                   secret=secrets.token_bytes(KEY_BYTES))


def write_key(path: str | Path, key: TeamKey) -> TeamKey:
    """Write ``key`` to a new file at ``path``, readable by its owner only (0600, created so:
    never readable by others, not even for an instant); an existing file is never replaced.
    Returns the key with its path.
    """
    path = Path(path)
    text = (
        '# The team key of nonholonomic_coverage (docs/security.md): a shared secret. Keep it\n'
        '# readable by its owner only (chmod 600), copy it only over a channel you trust (scp)\n'
        '# and give every node of the team its path: key_file:=THIS_FILE.\n'
        f'name: {key.name}\n'
        f'robots: {key.first}-{key.last}\n'
        f'secret: {key.secret.hex()}\n')
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f'key file {path} exists already; not replaced') from None
    except OSError as exc:
        raise KeyFileError(f'key file {path}: {exc.strerror}') from None
    with os.fdopen(fd, 'w') as f:
        f.write(text)
    return TeamKey(key.name, key.first, key.last, key.secret, str(path))


def load_key(path: str | Path) -> TeamKey:
    """The key in the file at ``path`` (written by :func:`write_key`).

    Raises KeyFileError naming the file when it is missing, readable by group or others (as
    ssh refuses such a private key), or not a key file.
    """
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as exc:
        raise KeyFileError(f'key file {path}: {exc.strerror}') from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f'key file {path} is accessible by others (mode '
                           f'{stat.S_IMODE(mode):04o}); chmod 600 {path}')
    values: dict[str, str] = {}
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith('#'):
            name, sep, value = line.partition(':')
            if not sep:
                raise KeyFileError(f'key file {path}: line {line[:20]!r}... is not name: value')
            values[name.strip()] = value.strip()
    missing = [k for k in ('name', 'robots', 'secret') if k not in values]
    if missing:
        raise KeyFileError(f'key file {path}: no {missing[0]}')
    try:
        first_text, _, last_text = values['robots'].partition('-')
        first, last = int(first_text), int(last_text)
    except ValueError:
        raise KeyFileError(f'key file {path}: robots must be FIRST-LAST, got '
                           f'{values["robots"]!r}') from None
    try:
        secret = bytes.fromhex(values['secret'])
    except ValueError:
        raise KeyFileError(f'key file {path}: the secret is not hexadecimal') from None
    if len(secret) != KEY_BYTES:
        raise KeyFileError(f'key file {path}: the secret has {len(secret)} bytes, not '
                           f'{KEY_BYTES}')
    if not 0 <= first <= last < 2**32:
        raise KeyFileError(f'key file {path}: robots {first}-{last} is no team')
    return TeamKey(values['name'], first, last, secret, str(path))


def key_from_parameters(authentication: object, key_file: object,
                        robot_ids: Sequence[int] = ()) -> TeamKey | None:
    """The key a node uses by its parameters ``authentication`` and ``key_file``: None when
    authentication is off (asked for explicitly). Raises ValueError naming the parameter for
    a value that is neither on nor off, an empty or unusable key_file, or a robot of this
    node (``robot_ids``) outside the key's team.
    """
    if authentication is False or authentication == 'off':
        return None
    if authentication is not True and authentication != 'on':
        raise ValueError(f'authentication must be true (on) or false (off), got '
                         f'{authentication!r}')
    if not isinstance(key_file, str) or not key_file:
        raise ValueError("key_file is empty: give the team's key file (coverage keys --out "
                         'FILE, then key_file:=FILE), or authentication:=off to run without '
                         'authentication')
    try:
        key = load_key(key_file)
    except KeyFileError as exc:
        raise ValueError(f'key_file: {exc}') from None
    outside = [i for i in robot_ids if not key.in_team(i)]
    if outside:
        raise ValueError(f'key_file: robot {outside[0]} is not in the team of {key_file} '
                         f'({key.team_text()})')
    return key


#: What a node logs when authentication is off (at error level, at start).
OFF_WARNING = ('AUTHENTICATION IS OFF (authentication:=false): this node signs nothing and '
               'takes any state and command on the domain; any process on ROS_DOMAIN_ID can '
               'steer the swarm (docs/security.md)')


def wall_microseconds() -> int:
    """The wall clock [us since the Unix epoch]: a sender's sequence and a receiver's now."""
    return time.time_ns() // 1000


class Sequencer:
    """A sender's sequence: strictly increasing, and at least the wall clock in
    microseconds, so a restarted sender continues above its earlier life's numbers.
    """

    def __init__(self, clock: Callable[[], int] = wall_microseconds) -> None:
        self.clock = clock
        self.last = 0

    def next(self) -> int:
        """The next sequence number."""
        self.last = max(self.last + 1, self.clock())
        return self.last


class Verifier:
    """A receiver's check of signed messages, with the last sequence it accepted per robot
    and kind. ``legacy``: take the tags of the first version too (the analysis of a bag).
    """

    def __init__(self, key: TeamKey, window_us: int = SEQUENCE_WINDOW_US,
                 clock: Callable[[], int] = wall_microseconds,
                 start_us: int | None = None, legacy: bool = False) -> None:
        self.key = key
        self.legacy = legacy
        self.window = window_us
        self.clock = clock
        #: the oldest sequence a robot's first message may have (FIRST_SEEN_GRACE_US)
        self.oldest_first = (clock() if start_us is None else start_us) - FIRST_SEEN_GRACE_US
        self.last: dict[tuple[bytes, int], int] = {}

    def state(self, m: StateFields, data: bytes | None = None,
              now_us: int | None = None) -> str | None:
        """:meth:`check` of a decoded coverage_msgs/AgentState ``m``; ``data``: the bytes it
        was decoded from, if the caller has them (its tag is then checked over them,
        :meth:`TeamKey.authentic`); ``now_us`` as :meth:`states`.
        """
        return self.states(((m, data),), now_us)[0]

    def states(self, batch: Sequence[tuple[StateFields, bytes | None]],
               now_us: int | None = None) -> list[str | None]:
        """:meth:`state` of every (decoded state, its bytes or None) of ``batch``, in order
        (each one's sequence checked after the ones before it), at the receiver's clock
        ``now_us`` (default now: reading the clock is a fifth of a check).

        The steps of :meth:`_signed` in one loop, the tag over little-endian bytes inlined:
        an agent checks every team mate's state of every tick (19 a tick at N = 20), and a
        batch of them checked one after the other finds the hash's code and data in the
        caches where checks spread between the decoding and the keeping of each state do
        not (test_auth checks it against the general check).
        """
        key = self.key
        first, last, base = key.first, key.last, key._mac
        pack, compare, in_order = _STATE_HEAD.pack, hmac.compare_digest, self._in_order
        now = self.clock() if now_us is None else now_us
        out: list[str | None] = []
        for m, data in batch:
            sequence, tag, robot_id = m.sequence, m.tag, m.robot_id
            if sequence == 0 and tag == ZERO_TAG:
                out.append(UNSIGNED)
                continue
            if not first <= robot_id <= last:
                out.append(OUTSIDE_TEAM)
                continue
            if data is not None and data[:2] == LITTLE_ENDIAN:   # TeamKey.serialized_tag
                mac = base.copy()
                mac.update(pack(STATE, robot_id, sequence))
                mac.update(memoryview(data)[4:-SIGNATURE_BYTES])
                authentic = compare(mac.digest(), tag)
            else:
                authentic = False
            if not authentic and not key.authentic_as_encoded(STATE, robot_id, m, data,
                                                              self.legacy):
                out.append(WRONG_TAG)
                continue
            out.append(in_order(STATE, robot_id, sequence, False, now))
        return out

    def status(self, m: StatusFields, data: bytes | None = None,
               now_us: int | None = None) -> str | None:
        """:meth:`check` of a decoded coverage_msgs/CoverageStatus (as :meth:`state`)."""
        return self._signed(STATUS, m.robot_id, m, data, now_us)

    def torques(self, robot_id: int, m: TorqueFields, data: bytes | None = None) -> str | None:
        """:meth:`check` of a decoded coverage_msgs/WheelTorques of robot ``robot_id`` (as
        :meth:`state`).
        """
        return self._signed(TORQUES, robot_id, m, data, None)

    def _signed(self, kind: bytes, robot_id: int, m: Any, data: bytes | None,
                now_us: int | None) -> str | None:
        """:meth:`check` of a message that carries its sequence and tag (STATE, STATUS,
        TORQUES).
        """
        sequence = m.sequence
        if sequence == 0 and m.tag == ZERO_TAG:
            return UNSIGNED
        key = self.key
        if not key.first <= robot_id <= key.last:
            return OUTSIDE_TEAM
        if not key.authentic(kind, robot_id, m, data, self.legacy):
            return WRONG_TAG
        return self._in_order(kind, robot_id, sequence, False, now_us)

    def density(self, m: Any) -> str | None:
        """:meth:`check` of a coverage_msgs/Density (an rclpy message or one deserialized
        from a bag), signed for OPERATOR_ID. A density stays in force however long ago it was
        signed (a reader that joins late gets it from the topic's history), so neither the
        window nor the first-seen rule applies: only the tag and the order (a density not
        newer than the last one accepted is REPLAYED).
        """
        try:
            sequence, tag, body = int(m.sequence), bytes(m.tag), density_body(m)
        except (AttributeError, TypeError, ValueError, struct.error):
            return UNSIGNED
        return self.check(DENSITY, OPERATOR_ID, sequence, tag, body)

    def check(self, kind: bytes, robot_id: int, sequence: int, tag: bytes, body: bytes,
              now_us: int | None = None) -> str | None:
        """None when the message (``body``: its canonical bytes, see the module docstring)
        is authentic and newer than the last one accepted of its robot and kind (it is then
        the last accepted); else the reason of its rejection, one of REASONS. REPLAYED is a
        message the team did sign, once. ``now_us``: the receiver's time [us] (default its
        wall clock; the analysis of a bag gives the time it was recorded). STALE is a
        sequence further than SEQUENCE_WINDOW_US from now, or the first one of its robot and
        kind signed more than FIRST_SEEN_GRACE_US before this receiver started (neither for
        OPERATOR_KINDS, which only OPERATOR_ID signs and no robot of the team may).
        """
        if sequence == 0 and tag == ZERO_TAG:
            return UNSIGNED
        operator = kind in OPERATOR_KINDS
        sender_known = robot_id == OPERATOR_ID if operator else self.key.in_team(robot_id)
        if not sender_known:
            return OUTSIDE_TEAM
        if not self.key.verifies(kind, robot_id, sequence, tag, body, self.legacy):
            return WRONG_TAG
        return self._in_order(kind, robot_id, sequence, operator, now_us)

    def sent(self, kind: bytes, robot_id: int, sequence: int) -> None:
        """The receiver's own process sent a message of ``kind`` for ``robot_id`` signed with
        ``sequence``: the last accepted of that robot and kind, as if its echo had been
        checked (an echo passed over unread; a replay of an older one is REPLAYED).
        """
        slot = (kind, robot_id)
        if sequence > self.last.get(slot, 0):
            self.last[slot] = sequence

    def _in_order(self, kind: bytes, robot_id: int, sequence: int, operator: bool,
                  now_us: int | None) -> str | None:
        """The sequence checks of :meth:`check` of an authentic message: None (it is then the
        last accepted of its robot and kind), STALE or REPLAYED.
        """
        now = self.clock() if now_us is None else now_us
        if not operator and abs(sequence - now) > self.window:
            return STALE
        slot = (kind, robot_id)
        last = self.last.get(slot)
        if last is None:
            if not operator and sequence < self.oldest_first:
                return STALE
        elif sequence <= last:
            return REPLAYED
        self.last[slot] = sequence
        return None


# -- canonical bodies ---------------------------------------------------------------------------
_TEXTS: dict[str, bytes] = {}


def _text(value: str) -> bytes:
    """A string's canonical bytes (the few that recur, frame ids and names, remembered)."""
    out = _TEXTS.get(value)
    if out is None:
        raw = value.encode('utf-8')
        out = _U32.pack(len(raw)) + raw
        if len(_TEXTS) < 4096:
            _TEXTS[value] = out
    return out


def state_body(sec: int, nanosec: int, frame_id: str, robot_id: int, name: str, tick: int,
               x: float, y: float, theta: float, v: float, w: float, radius: float,
               impersonated: bool) -> bytes:
    """The version-1 canonical bytes of a coverage_msgs/AgentState (every field but sequence
    and tag, packed): bags recorded with STATE_V1 tags.
    """
    return _STAMP.pack(sec, nanosec) + _text(frame_id) + _U32.pack(robot_id) + _text(name) + \
        _STATE_TAIL.pack(tick, x, y, theta, v, w, radius, impersonated)


def torques_body(sec: int, nanosec: int, frame_id: str, right: float, left: float) -> bytes:
    """The version-1 canonical bytes of a coverage_msgs/WheelTorques (but sequence and tag,
    packed): bags recorded with TORQUES_V1 tags.
    """
    return _STAMP.pack(sec, nanosec) + _text(frame_id) + _TORQUES.pack(right, left)


def twist_body(sec: int, nanosec: int, frame_id: str, twist: Sequence[float]) -> bytes:
    """The canonical bytes of a geometry_msgs/TwistStamped (linear x y z, angular x y z)."""
    return _STAMP.pack(sec, nanosec) + _text(frame_id) + _SIX.pack(*twist)


def odometry_body(sec: int, nanosec: int, frame_id: str, child_frame_id: str,
                  values: Sequence[float]) -> bytes:
    """The canonical bytes of a nav_msgs/Odometry: its header, child frame, pose (position
    x y z, orientation x y z w) and twist (linear x y z, angular x y z), ``values`` in that
    order. The covariances are not covered: no receiver here reads them.
    """
    return _STAMP.pack(sec, nanosec) + _text(frame_id) + _text(child_frame_id) + \
        _ODOMETRY.pack(*values)


def pose_body(sec: int, nanosec: int, frame_id: str, values: Sequence[float]) -> bytes:
    """The canonical bytes of a geometry_msgs/PoseStamped: its header and pose (position
    x y z, orientation x y z w), ``values`` in that order.
    """
    return _STAMP.pack(sec, nanosec) + _text(frame_id) + _POSE.pack(*values)


def status_body(*, sec: int, nanosec: int, frame_id: str, robot_id: int, tick: int,
                polygon: Sequence[tuple[float, float]], cell_mass: float,
                centroid: tuple[float, float], position_error: float, cell_cost: float,
                neighbour_count: int, cell_exact: bool, v_desired: float, w_desired: float,
                repulsing_neighbours: int, compute_time: float, rejected_messages: int,
                braking: str, step_interval: float, max_neighbour_age: float,
                impersonations: int, density_stamp: float = 0.0, density_changes: int = 0,
                suspect_robots: Sequence[int],
                rejected_unauthenticated: int, rejected_implausible: int,
                odometry_writers: int) -> bytes:
    """The version-1 canonical bytes of a coverage_msgs/CoverageStatus (but sequence and
    tag, packed; bags recorded with STATUS_V1 tags): the cell's vertices as float32 x, y (as
    the message stores them; their z is 0), the centroid's z 0.
    """
    vertices = struct.pack(f'<I{2 * len(polygon)}f', len(polygon),
                           *(c for point in polygon for c in point))
    return b''.join((
        _STAMP.pack(sec, nanosec), _text(frame_id), _HEAD.pack(robot_id, tick), vertices,
        _STATUS_A.pack(cell_mass, centroid[0], centroid[1], 0.0, position_error, cell_cost),
        _STATUS_B.pack(neighbour_count, cell_exact, v_desired, w_desired, repulsing_neighbours,
                       compute_time, rejected_messages),
        _text(braking), _STATUS_C.pack(step_interval, max_neighbour_age),
        _DENSITY.pack(density_stamp, density_changes), _U64.pack(impersonations),
        struct.pack(f'<I{len(suspect_robots)}I', len(suspect_robots), *suspect_robots),
        _STATUS_D.pack(rejected_unauthenticated, rejected_implausible, odometry_writers)))


def state_body_of(m: StateFields) -> bytes:
    """:func:`state_body` of a decoded AgentState."""
    return state_body(m.sec, m.nanosec, m.frame_id, m.robot_id, m.name, m.tick, m.x, m.y,
                      m.theta, m.v, m.w, m.radius, m.impersonated)


def _status_fields(m: StatusFields) -> dict[str, Any]:
    """The fields of a decoded CoverageStatus but its stamp, sequence and tag: the keyword
    arguments :func:`status_body` and :func:`encode_coverage_status` share.
    """
    fields = m._asdict()
    for name in ('stamp', 'sec', 'nanosec', 'sequence', 'tag'):
        del fields[name]
    return fields


def status_body_of(m: StatusFields) -> bytes:
    """:func:`status_body` of a decoded CoverageStatus."""
    return status_body(sec=m.sec, nanosec=m.nanosec, **_status_fields(m))


def torques_body_of(m: TorqueFields) -> bytes:
    """:func:`torques_body` of decoded WheelTorques."""
    return torques_body(m.sec, m.nanosec, m.frame_id, m.right, m.left)


def encoded_state(m: StateFields) -> bytes:
    """A decoded AgentState encoded again as wire encodes it (version 2's canonical form)."""
    return encode_agent_state((m.sec, m.nanosec), m.frame_id, m.robot_id, m.name, m.tick, m.x,
                              m.y, m.theta, m.v, m.w, m.radius, m.impersonated, m.sequence,
                              m.tag)


def encoded_status(m: StatusFields) -> bytes:
    """A decoded CoverageStatus encoded again as wire encodes it (version 2's canonical
    form: the vertices' and the centroid's z 0).
    """
    return encode_coverage_status(stamp=(m.sec, m.nanosec), sequence=m.sequence, tag=m.tag,
                                  **_status_fields(m))


def encoded_torques(m: TorqueFields) -> bytes:
    """Decoded WheelTorques encoded again as wire encodes them (version 2's canonical form)."""
    return encode_wheel_torques((m.sec, m.nanosec), m.frame_id, m.right, m.left, m.sequence,
                                m.tag)


#: Per kind of a message that carries its sequence and tag: its fields encoded (version 2),
#: its version-1 kind and its version-1 body (:meth:`TeamKey.authentic`).
_SIGNED: dict[bytes, tuple[Callable[[Any], bytes], bytes, Callable[[Any], bytes]]] = {
    STATE: (encoded_state, STATE_V1, state_body_of),
    STATUS: (encoded_status, STATUS_V1, status_body_of),
    TORQUES: (encoded_torques, TORQUES_V1, torques_body_of),
}


def odometry_body_of(m: OdometryFields) -> bytes:
    """:func:`odometry_body` of a decoded Odometry."""
    return odometry_body(m.sec, m.nanosec, m.frame_id, m.child_frame_id, m.values)


def pose_body_of(m: OdometryFields) -> bytes:
    """:func:`pose_body` of a decoded PoseStamped (wire.decode_pose_stamped)."""
    return pose_body(m.sec, m.nanosec, m.frame_id, m.values)


def twist_body_of(m: TwistFields) -> bytes:
    """:func:`twist_body` of a decoded TwistStamped."""
    return twist_body(m.sec, m.nanosec, m.frame_id, m.twist)


def density_body(m: Any) -> bytes:
    """The canonical bytes of a coverage_msgs/Density (but sequence and tag), from an rclpy
    message or one deserialized from a bag: the header, the normalization, the constant and
    per component its weight, mean (x y z), covariance (4) and velocity (x y z).
    """
    stamp = m.header.stamp
    parts = [_STAMP.pack(int(stamp.sec), int(stamp.nanosec)), _text(str(m.header.frame_id)),
             _text(str(m.normalization)), struct.pack('<dI', float(m.constant),
                                                     len(m.components))]
    for c in m.components:
        cov = [float(v) for v in c.covariance]
        parts.append(_COMPONENT.pack(float(c.weight), float(c.mean.x), float(c.mean.y),
                                     float(c.mean.z), *cov, float(c.velocity.x),
                                     float(c.velocity.y), float(c.velocity.z)))
    return b''.join(parts)


class Signer:
    """What a sender puts on its messages: its sequence and the tag under ``key``; with no
    key (authentication off) sequence 0 and a zero tag, which every verifying receiver
    rejects as unsigned. The encoders return the serialized messages
    (:mod:`coverage_agents.messages.wire`).
    """

    def __init__(self, key: TeamKey | None, sequencer: Sequencer | None = None) -> None:
        self.key = key
        self.sequencer = sequencer or Sequencer()

    def _sign(self, kind: bytes, robot_id: int, body: Callable[[], bytes]) -> tuple[int, bytes]:
        """(sequence, tag) of a message of ``kind`` with the (version-1) canonical ``body``."""
        if self.key is None:
            return 0, ZERO_TAG
        sequence = self.sequencer.next()
        return sequence, self.key.tag(kind, robot_id, sequence, body())

    def _signed(self, kind: bytes, robot_id: int,
                encode: Callable[[int, bytes], bytes]) -> bytes:
        """``encode(sequence, tag)``, a serialized message that ends with them, signed: encoded
        with the next sequence and a zero tag, whose bytes the tag then covers and replaces.
        """
        if self.key is None:
            return encode(0, ZERO_TAG)
        sequence = self.sequencer.next()
        data = encode(sequence, ZERO_TAG)
        return data[:-TAG_BYTES] + self.key.serialized_tag(kind, robot_id, sequence, data)

    def state(self, stamp: float, frame_id: str, robot_id: int, name: str, tick: int,
              x: float, y: float, theta: float, v: float, w: float, radius: float,
              impersonated: bool) -> bytes:
        """A signed coverage_msgs/AgentState."""
        return self._signed(STATE, robot_id, lambda sequence, tag: encode_agent_state(
            stamp, frame_id, robot_id, name, tick, x, y, theta, v, w, radius, impersonated,
            sequence, tag))

    def torques(self, robot_id: int, stamp: float, frame_id: str, right: float,
                left: float) -> bytes:
        """Signed coverage_msgs/WheelTorques of robot ``robot_id``."""
        return self._signed(TORQUES, robot_id, lambda sequence, tag: encode_wheel_torques(
            stamp, frame_id, right, left, sequence, tag))

    def twist(self, robot_id: int, stamp: float, frame_id: str, v: float,
              w: float) -> tuple[bytes, bytes | None]:
        """A geometry_msgs/TwistStamped (v, w) of robot ``robot_id`` and the coverage_msgs/Tags
        to publish beside it (None when not signing).
        """
        twist = encode_twist_stamped(stamp, frame_id, v, w)
        if self.key is None:
            return twist, None
        sec, nanosec = split_seconds(stamp)
        sequence, tag = self._sign(TWIST, robot_id, lambda: twist_body(
            sec, nanosec, frame_id, (v, 0.0, 0.0, 0.0, 0.0, w)))
        return twist, encode_tags(stamp, frame_id, sequence, [robot_id], tag)

    def odometry_tags(self, stamp: float, frame_id: str,
                      bodies: Sequence[tuple[int, bytes]], kind: bytes = ODOMETRY
                      ) -> bytes | None:
        """The coverage_msgs/Tags of the measurements of robots (id, canonical body) stamped
        ``stamp``: odometry, or with ``kind`` POSE motion-capture poses (None when not
        signing).
        """
        if self.key is None:
            return None
        sequence = self.sequencer.next()
        tags = b''.join(self.key.tag(kind, i, sequence, body) for i, body in bodies)
        return encode_tags(stamp, frame_id, sequence, [i for i, _ in bodies], tags)

    def density(self, msg: Any) -> Any:
        """``msg`` (a coverage_msgs/Density, filled but for sequence and tag) signed for
        OPERATOR_ID, in place (sequence 0 and a zero tag without a key); returned.
        """
        sequence, tag = self._sign(DENSITY, OPERATOR_ID, lambda: density_body(msg))
        msg.sequence = sequence
        msg.tag = list(tag)
        return msg

    def status(self, stamp: float, **fields: Any) -> bytes:
        """A signed coverage_msgs/CoverageStatus: ``fields`` are the keyword arguments of
        :func:`encode_coverage_status` but stamp, sequence and tag.
        """
        return self._signed(STATUS, int(fields['robot_id']), lambda sequence, tag:
                            encode_coverage_status(stamp=stamp, sequence=sequence, tag=tag,
                                                   **fields))


# -- messages of a standard type, with their tags beside them -------------------------------------
_T = TypeVar('_T')
Stamp = tuple[int, int]


class TaggedStream(Generic[_T]):
    """The messages of one robot on a topic of a standard type (nav_msgs/Odometry,
    geometry_msgs/TwistStamped), each taken only once a tag published beside it
    (coverage_msgs/Tags) verifies over it: a second writer without the key is ignored
    message by message. Messages and tags meet by stamp, in either order; a few stamps are
    kept (``depth``), a few candidates and tags each (``per_stamp``), so a flood cannot
    grow it. :meth:`message` and :meth:`tags` return what became decidable: (item, None)
    for the message taken, (item, reason) for each one refused.
    """

    def __init__(self, verifier: Verifier, kind: bytes, robot_id: int, depth: int = 8,
                 per_stamp: int = 4) -> None:
        self.verifier = verifier
        self.kind = kind
        self.robot_id = robot_id
        self.depth = depth
        self.per_stamp = per_stamp
        self.candidates: OrderedDict[Stamp, list[tuple[bytes, _T]]] = OrderedDict()
        self.tag_list: OrderedDict[Stamp, list[tuple[int, bytes]]] = OrderedDict()
        self.taken: OrderedDict[Stamp, None] = OrderedDict()

    def message(self, stamp: Stamp, body: bytes, item: _T) -> list[tuple[_T, str | None]]:
        """A message stamped ``stamp`` with canonical bytes ``body``."""
        if stamp in self.taken:
            return [(item, 'a second message for a stamp already taken')]
        pending = self.candidates.setdefault(stamp, [])
        if len(pending) >= self.per_stamp:
            return [(item, 'too many messages for one stamp')]
        pending.append((body, item))
        return self._settle(stamp) + self._trim()

    def tags(self, stamp: Stamp, sequence: int, tag: bytes) -> list[tuple[_T, str | None]]:
        """The tag of this robot's message stamped ``stamp``."""
        if stamp in self.taken:
            return []
        pending = self.tag_list.setdefault(stamp, [])
        if len(pending) < self.per_stamp:
            pending.append((sequence, tag))
        return self._settle(stamp) + self._trim()

    def _settle(self, stamp: Stamp) -> list[tuple[_T, str | None]]:
        candidates = self.candidates.get(stamp)
        tags = self.tag_list.get(stamp)
        if not candidates or not tags:
            return []
        for k, (body, item) in enumerate(candidates):
            for sequence, tag in tags:
                if self.verifier.check(self.kind, self.robot_id, sequence, tag, body) is None:
                    del self.candidates[stamp]
                    del self.tag_list[stamp]
                    self.taken[stamp] = None
                    while len(self.taken) > self.depth:
                        self.taken.popitem(last=False)
                    others = [(other, 'no valid tag (another writer)')
                              for j, (_, other) in enumerate(candidates) if j != k]
                    return [(item, None), *others]
        return []

    def _trim(self) -> list[tuple[_T, str | None]]:
        out: list[tuple[_T, str | None]] = []
        while len(self.candidates) > self.depth:
            _, dropped = self.candidates.popitem(last=False)
            out += [(item, 'no valid tag') for _, item in dropped]
        while len(self.tag_list) > self.depth:
            self.tag_list.popitem(last=False)
        return out

    def forget_before(self, stamp: Stamp) -> list[tuple[_T, str | None]]:
        """Give up on the messages stamped before ``stamp`` (a newer one was taken): they
        are refused, no tag came for them.
        """
        out: list[tuple[_T, str | None]] = []
        for old in [s for s in self.candidates if s < stamp]:
            out += [(item, 'no valid tag') for _, item in self.candidates.pop(old)]
        for old in [s for s in self.tag_list if s < stamp]:
            del self.tag_list[old]
        return out
