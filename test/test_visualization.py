"""Seeing the swarm: the markers a real run recorded (read with the mcap library, not the
recorder's rosbags path) and the animation made from that bag.

One short run of three robots with avoidance serves every assertion; robot_1 is killed at
t = 1 s, so once it is silent it must be drawn grey with the obstacle its team keeps clear
of, its live markers deleted. The run is served live (--live) to a
WebSocket client speaking Foxglove's protocol while it runs.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import socket
import struct
import subprocess
from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

from coverage_sim.record.analysis import compute_metrics, read_bag
from coverage_sim.record.bagtypes import coverage_typestore
from coverage_sim.view.animation import FrameRenderer, save_frame, write_video
from coverage_sim.view.swarm_view import robot_colour
from coverage_sim.world.scenario import load_scenario
from ros_helpers import (
    NO_AUTH,
    ROOT,
    executable,
    private_domain,
    ros_env,
    scenario_only_bag,
    start_node,
    stop,
    wait_for_line,
)

S3 = ROOT / 'config' / 'scenarios' / 's3_bimodal.yaml'
N = 3
MARKER = {'ADD': 0, 'DELETE': 2, 'CYLINDER': 3, 'SPHERE': 2, 'LINE_STRIP': 4}


def stamp(header):
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def free_port():
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


async def foxglove_client(port, proc, wanted):
    """Subscribe to every channel the live view advertises; the messages received per topic
    (the CDR payloads) until ``wanted`` of each came or the run ended.
    """
    import websockets
    while True:
        try:
            ws = await websockets.connect(f'ws://127.0.0.1:{port}',
                                          subprotocols=['foxglove.sdk.v1'])
            break
        except OSError:
            assert proc.poll() is None, 'the run ended before the live view was up'
            await asyncio.sleep(0.1)
    channels, topics, received = {}, {}, defaultdict(list)
    async with ws:
        while proc.poll() is None:
            try:
                message = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            except websockets.ConnectionClosed:     # the run ended, the live view with it
                break
            if isinstance(message, str):
                info = json.loads(message)
                if info['op'] == 'advertise':
                    subs = []
                    for k, channel in enumerate(info['channels'], start=len(topics) + 1):
                        channels[channel['topic']] = channel
                        topics[k] = channel['topic']
                        subs.append({'id': k, 'channelId': channel['id']})
                    await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                continue
            opcode, sub, _ = struct.unpack_from('<BIQ', message)
            assert opcode == 1                                   # MessageData
            received[topics[sub]].append(message[13:])
            if len(topics) and all(len(received[t]) >= wanted for t in topics.values()):
                break
    return channels, received


@pytest.fixture(scope='module')
def live_run(tmp_path_factory):
    """The one run of this module (served live to a Foxglove WebSocket client as it runs)."""
    out = tmp_path_factory.mktemp('viz') / 'run'
    port = free_port()
    proc = subprocess.Popen([str(executable('coverage')), 'run', str(S3), '--out', str(out),
                             '--no-progress', '--seed', '2', '--set', f'robots.count={N}',
                             '--duration', '6', '--fault', 'kill:robot_1@0.5', '--live',
                             '--live-port', str(port)],
                            env=ros_env(private_domain()), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        live = asyncio.run(foxglove_client(port, proc, wanted=5))
        output = proc.communicate(timeout=300)[0]
    finally:
        if proc.poll() is None:
            stop(proc)
    assert proc.returncode == 0, output
    return out, live


@pytest.fixture(scope='module')
def run(live_run):
    return live_run[0]


@pytest.mark.ros
def test_the_live_view_serves_markers_and_odometry_to_a_websocket_client(live_run):
    _, (channels, received) = live_run
    wanted = {'/coverage/markers', *(f'/robot_{i}/odom' for i in range(N))}
    assert set(channels) == wanted
    store = coverage_typestore()
    for topic in wanted:
        channel = channels[topic]
        assert (channel['encoding'], channel['schemaEncoding']) == ('cdr', 'ros2msg')
        assert len(received[topic]) >= 5, {t: len(m) for t, m in received.items()}
        msgs = [store.deserialize_cdr(data, channel['schemaName']) for data in received[topic]]
        if topic == '/coverage/markers':       # the first arrays may precede the first states
            assert any({m.ns for m in msg.markers} >= {'robot_0', 'domain', 'density'}
                       for msg in msgs)
        else:
            assert all(msg.header.frame_id == 'world' and
                       math.isfinite(msg.pose.pose.position.x) for msg in msgs)


@pytest.fixture(scope='module')
def recorded(run):
    """(marker arrays in bag order, {(robot, stamp): status}, [(robot, stamp)] of states)."""
    arrays, statuses, states = [], {}, []
    with open(next((run / 'bag').glob('*.mcap')), 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(
                topics=['/coverage/markers', '/coverage/status', '/coverage/agent_states']):
            if channel.topic == '/coverage/markers':
                arrays.append(msg.markers)
            elif channel.topic == '/coverage/status':
                statuses[(msg.robot_id, stamp(msg.header))] = msg
            else:
                states.append((msg.robot_id, stamp(msg.header)))
    return arrays, statuses, states


@pytest.mark.ros
def test_every_robot_has_a_disk_its_cell_from_status_and_its_centroid(run, recorded):
    arrays, statuses, _ = recorded
    radius = load_scenario(run / 'scenario.yaml').radius
    assert len(arrays) >= 40          # 10 Hz over 6 s of sim time
    checked = defaultdict(int)
    seen = set()
    for markers in arrays:
        keys = [(m.ns, m.id) for m in markers]
        assert len(keys) == len(set(keys))                 # one marker per ns/id per array
        assert all(m.header.frame_id == 'world' for m in markers)
        by_key = {(m.ns, m.id): m for m in markers if m.action == MARKER['ADD']}
        for i in (0, 2):                # alive the whole run: drawn from their first state on
            disk = by_key.get((f'robot_{i}', 0))
            if disk is None:
                assert i not in seen, f'robot_{i} vanished from the markers'
                continue
            seen.add(i)
            assert disk.type == MARKER['CYLINDER']
            assert disk.scale.x == pytest.approx(2 * radius)
            cell = by_key.get((f'robot_{i}', 2))
            if cell is None:                               # before its first status
                continue
            status = statuses[(i, stamp(cell.header))]
            vertices = [(p.x, p.y) for p in status.cell.points]
            assert cell.type == MARKER['LINE_STRIP']
            assert [(p.x, p.y) for p in cell.points] == vertices + vertices[:1]
            centroid = by_key[(f'robot_{i}', 3)]
            assert centroid.type == MARKER['SPHERE']
            assert (centroid.pose.position.x, centroid.pose.position.y) == \
                (status.centroid.x, status.centroid.y)
            checked[i] += 1
    assert checked[0] >= len(arrays) - 3 and checked[2] >= len(arrays) - 3, checked
    # Avoidance is on: detection and repulsion circles; and the density's centres.
    last = {(m.ns, m.id) for m in arrays[-1]}
    assert {('robot_0', 5), ('robot_0', 6), ('density', 0), ('density', 100)} <= last


@pytest.mark.ros
def test_marker_ids_are_stable_and_a_silent_robot_is_drawn_grey_where_it_was(recorded):
    arrays, _, states = recorded
    kinds = {}
    ids = defaultdict(list)
    deleted_at = {}
    for k, markers in enumerate(arrays):
        robot_ids = defaultdict(set)
        for m in markers:
            if m.action == MARKER['DELETE']:
                deleted_at.setdefault(m.ns, k)
                continue
            assert kinds.setdefault((m.ns, m.id), m.type) == m.type   # same marker, same id
            robot_ids[m.ns].add(m.id)
        for ns, found in robot_ids.items():
            if ns.startswith('robot_') and 2 in found:
                ids[ns].append(frozenset(found))
    for ns in ('robot_0', 'robot_2'):
        assert len(set(ids[ns])) == 1, set(ids[ns])                 # the same ids every time
    live = set(ids['robot_0'][0])
    assert set(deleted_at) == {'robot_1'}
    k = deleted_at['robot_1']
    assert k > 0 and any(m.ns == 'robot_1' and m.id == 2 for m in arrays[k - 1])  # it had a cell
    last_state = max(t for i, t in states if i == 1)
    assert stamp(arrays[k][0].header) > last_state                  # after it fell silent
    for markers in arrays[k:]:     # from then on: a grey disk, its label, the obstacle's ring
        mine = [m for m in markers if m.ns == 'robot_1']
        assert {m.id for m in mine if m.action == MARKER['DELETE']} == live - {0, 7}
        added = {m.id: m for m in mine if m.action != MARKER['DELETE']}
        assert set(added) == {0, 7, 8}
        assert added[0].color.r == added[0].color.g == added[0].color.b
        assert added[7].text == '1 (silent)'
        disk, ring = added[0].pose.position, added[8].pose.position
        assert math.hypot(ring.x - disk.x, ring.y - disk.y) < 0.05    # round where it stood
        radius = max(math.hypot(q.x, q.y) for q in added[8].points)
        assert radius >= added[0].scale.x / 2 - 1e-9                  # and at least its body


@pytest.fixture(scope='module')
def video(run):
    res = subprocess.run([str(executable('coverage')), 'analyze', str(run), '--video',
                          '--no-figures'], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f'{json.loads((run / "summary.json").read_text())["ticks"]} frames' in res.stderr
    return run / 'figures' / 'run.mp4'


def probe(path):
    res = subprocess.run(['ffprobe', '-v', 'error', '-count_frames', '-select_streams', 'v:0',
                          '-show_entries', 'stream=nb_read_frames,width,height',
                          '-of', 'json', str(path)], capture_output=True, text=True, check=True)
    return json.loads(res.stdout)['streams'][0]


@pytest.mark.ros
def test_the_video_has_a_frame_per_tick_and_it_moves(run, video):
    ticks = json.loads((run / 'summary.json').read_text())['ticks']
    info = probe(video)
    # A 6 s run is shorter than the 10 s minimum of a video: every tick is a frame.
    assert int(info['nb_read_frames']) == ticks
    assert (info['width'], info['height']) == (640, 640)
    raw = subprocess.run(['ffmpeg', '-v', 'error', '-i', str(video), '-f', 'rawvideo',
                          '-pix_fmt', 'gray', '-'], capture_output=True, check=True).stdout
    frames = np.frombuffer(raw, np.uint8).reshape(ticks, 640, 640)
    unchanged = [k for k in range(ticks - 1)
                 if np.array_equal(frames[k], frames[k + 1])]
    assert not unchanged, unchanged                  # every frame differs from the next
    assert (run / 'figures' / 'run_frame.png').stat().st_size > 10_000


@pytest.mark.ros
def test_a_frame_shows_each_robot_in_its_colour(run, tmp_path):
    data = read_bag(run)
    metrics = compute_metrics(data)
    dropped = np.nonzero(~data.live[:, 1])[0]
    assert len(dropped) > 0                                          # robot_1 was dropped
    row = int(dropped[len(dropped) // 2])                            # a tick without it
    path = save_frame(data, metrics, row, tmp_path / 'frame.png')
    pixels = np.asarray(Image.open(path).convert('RGB')).astype(int)
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50        # not blank
    renderer = FrameRenderer(data, metrics)
    try:
        assert np.array_equal(renderer.render(row), pixels)
        ax = renderer.fig.axes[0]
        height = pixels.shape[0]
        for i in range(N):
            x, y, theta = data.states[row, i, :3]     # half a radius beside the heading line
            side = 0.5 * data.scenario.radius
            px, py = ax.transData.transform((x - side * np.sin(theta), y + side * np.cos(theta)))
            r, c = height - int(round(py)), int(round(px))
            seen = np.median(pixels[r - 3:r + 4, c - 3:c + 4].reshape(-1, 3), axis=0)
            want = (np.array(robot_colour(i)) if data.live[row, i] else np.full(3, 0.6))
            assert np.abs(seen / 255 - want).max() < 0.2, (i, seen, want, data.live[row])
    finally:
        renderer.close()


@pytest.mark.ros
def test_without_ffmpeg_the_animation_is_a_gif(run, tmp_path):
    full = read_bag(run)
    ticks = 15                                      # the first ticks are enough for a GIF
    data = dataclasses.replace(full, t=full.t[:ticks], states=full.states[:ticks],
                               torques=full.torques[:ticks], live=full.live[:ticks])
    path = write_video(data, compute_metrics(data), tmp_path, 'gif')
    with Image.open(path) as gif:
        assert gif.size == (320, 320)
        assert gif.n_frames == ticks
        frames = []
        for k in range(gif.n_frames):
            gif.seek(k)
            frames.append(np.asarray(gif.convert('RGB')).astype(int))
    assert all(np.abs(a - b).sum() > 0 for a, b in zip(frames, frames[1:]))


def test_a_bag_without_odometry_gets_no_video_and_a_message_naming_the_topics(tmp_path):
    bag = scenario_only_bag(tmp_path / 'bag', load_scenario(S3, [f'robots.count={N}']).raw)
    res = subprocess.run([str(executable('coverage')), 'analyze', str(bag), '--video'],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "/robot_0/odom', '/robot_1/odom', '/robot_2/odom'" in res.stderr
    assert not (tmp_path / 'figures' / 'run.mp4').exists()


def test_reproduce_makes_an_animation_per_case_with_video(tmp_path):
    res = subprocess.run([str(executable('coverage')), 'reproduce', '--out', str(tmp_path),
                          '--case', 's3_bimodal', '--engine',
                          'reference', '--set', 'duration=0.5', '--set', 'robots.count=3',
                          '--video'], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert int(probe(tmp_path / 's3_bimodal' / 'figures' / 'run.mp4')['nb_read_frames']) == 11


@pytest.mark.ros
def test_the_visualizer_draws_only_states_an_agent_would_accept(tmp_path):
    import time

    from test_faults import Probe
    from visualization_msgs.msg import MarkerArray

    from coverage_agents.nodes.ros_common import RELIABLE
    from ros_helpers import stop

    domain = private_domain()
    log = tmp_path / 'visualizer.log'
    proc = start_node('visualizer', log, domain, '-p', 'expected_robots:=3', *NO_AUTH,
                      '-p', 'stale_after:=1e6')
    try:
        assert wait_for_line(log, 'markers on /coverage/markers')
        with Probe(domain) as probe:
            arrays = []
            probe.node.create_subscription(MarkerArray, '/coverage/markers', arrays.append,
                                           RELIABLE)
            assert probe.wait_for(
                lambda: probe.matched_readers(probe.state_pub) > 0 and arrays)
            now = time.time()
            probe.state(0, 1, 0.5, 0.5, stamp=now)                    # good
            probe.state(1, 1, math.nan, 0.5, stamp=now)               # NaN
            probe.state(2, 1, 1.5, 1.5, frame='map', stamp=now)       # foreign frame
            # A drawing takes each robot's newest: the next one of robot 1 after one. (Not in
            # the team: refused on arrival, after the NaN's warning, which is logged then.)
            probe.spin(1.0)
            probe.state(1, 1, 1.5, 1.5, name='robot_2', stamp=now)    # name and id disagree
            probe.state(7, 1, 1.5, 1.5, stamp=now)                    # not in the team
            probe.spin(1.0)
            drawn = {m.ns for m in arrays[-1].markers if m.ns.startswith('robot_')}
            assert drawn == {'robot_0'}
    finally:
        assert stop(proc) == 0
    text = log.read_text()
    assert 'not drawn: robot 1: non-finite x (nan)' in text
    assert '5 states or cells not drawn' not in text and '4 states or cells not drawn' in text


def test_the_visualizer_checks_a_robots_motion_with_the_agents_bounds_and_slack():
    # speed limit (v_max, max_speed_accepted) and the slack of the sensors' noise
    # (AgentConfig.motion_slack): without position_noise it refused moves the agents accept
    from coverage_sim.view.visualizer_node import SHARED
    assert {'v_max', 'max_speed_accepted', 'position_noise'} <= set(SHARED)
