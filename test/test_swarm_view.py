"""The swarm view and its markers without ROS processes: what is drawn, what is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import Marker, MarkerArray

from coverage_agents.core.density import density_from_config
from coverage_agents.core.geometry import ConvexDomain
from coverage_agents.core.validation import StateBounds
from coverage_sim.view.animation import frame_plan
from coverage_sim.view.marker_wire import encode_marker_array
from coverage_sim.view.markers import ROBOT_IDS, swarm_markers, world_markers
from coverage_sim.view.swarm_view import SwarmView, circle, ellipse, robot_colour

DOMAIN = ConvexDomain.rectangle(2.0, 2.0)
DENSITY = density_from_config({'type': 'gaussian_mixture', 'components': [
    {'mean': [0.5, 0.5], 'sigma': 0.2},
    {'mean': [1.5, 1.5], 'covariance': [[0.09, 0.03], [0.03, 0.04]]}]})
CELL = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
WORLD = world_markers(DOMAIN, DENSITY, 'world')


def drawn(robots, world=WORLD, **kw):
    """The MarkerArray a subscriber receives: swarm_markers through their bytes."""
    return deserialize_message(encode_marker_array(swarm_markers(robots, world=world, **kw)),
                               MarkerArray)


def view(**kw):
    return SwarmView(frame_id='world', bounds=StateBounds.for_domain(DOMAIN, 10.0, 100.0),
                     stale_after=0.5, team_size=3, **kw)


def good_state(swarm, i=0, t=1.0, **kw):
    fields = dict(robot_id=i, name=f'robot_{i}', frame_id='world', x=0.5, y=0.5, theta=0.3,
                  v=0.1, w=0.0, radius=0.08, stamp=t)
    fields.update(kw)
    return swarm.add_state(**fields)


@pytest.mark.parametrize('bad', [
    {'x': math.nan}, {'theta': math.inf}, {'stamp': math.nan}, {'frame_id': 'map'},
    {'name': 'robot_7'}, {'robot_id': 3, 'name': 'robot_3'}, {'v': 1e9}, {'w': 1e3},
    {'radius': -0.1}, {'radius': 5.0}, {'x': 1e6}, {'y': -50.0}, {'x': 1e308}])
def test_a_state_an_agent_would_refuse_draws_nothing_and_is_counted(bad):
    v = view()
    assert not good_state(v, **bad)
    assert v.rejected == 1 and v.last_rejection
    assert v.frame() == ([], [])


def test_a_bad_cell_is_refused_and_the_robot_is_drawn_without_it():
    v = view()
    assert good_state(v)
    assert not v.add_status(0, 'world', [(0.0, 0.0), (math.nan, 0.0), (1.0, 1.0)],
                            (0.5, 0.5), 1.0)
    assert not v.add_status(0, 'odom', CELL, (0.5, 0.5), 1.0)
    assert not v.add_status(0, 'world', CELL, (500.0, 0.5), 1.0)
    assert v.rejected == 3
    robots, _ = v.frame()
    assert robots[0].cell is None
    assert v.add_status(0, 'world', CELL, (0.5, 0.5), 1.0)
    assert v.frame()[0][0].cell.polygon == tuple(CELL)


def test_an_older_state_does_not_replace_a_newer_one():
    v = view()
    assert good_state(v, t=2.0, x=1.0)
    assert not good_state(v, t=1.0, x=0.2)
    assert v.frame()[0][0].state.x == 1.0


def test_a_silent_robot_stays_drawn_as_the_obstacle_its_team_keeps_clear_of():
    v = view()
    good_state(v, 0, t=1.0)
    good_state(v, 1, t=1.0, x=1.0, v=0.1)               # heading 0.3 rad at 0.1 m/s
    v.add_status(1, 'world', CELL, (0.5, 0.5), 1.0)
    good_state(v, 0, t=1.6)
    robots, went_silent = v.frame()
    assert went_silent == [1] and [(r.robot_id, r.silent) for r in robots] == [(0, False),
                                                                              (1, True)]
    silent = robots[1]
    assert silent.cell is None and (silent.state.x, silent.state.y) == (1.0, 0.5)
    # the disk through where it was heard and where it was predicted 0.5 s on (5 cm ahead)
    ahead = (1.0 + 0.05 * math.cos(0.3), 0.5 + 0.05 * math.sin(0.3))
    ob = silent.obstacle
    assert math.isclose(ob.radius, 0.08 + 0.025, rel_tol=1e-6)
    assert math.isclose(ob.x, (1.0 + ahead[0]) / 2) and math.isclose(ob.y, (0.5 + ahead[1]) / 2)
    assert v.frame()[1] == []                             # reported once, still drawn
    assert [r.silent for r in v.frame()[0]] == [False, True]
    good_state(v, 1, t=1.7)
    robots, _ = v.frame()
    assert [(r.robot_id, r.silent, r.revived) for r in robots] == [(0, False, False),
                                                                   (1, False, True)]
    assert [r.revived for r in v.frame()[0]] == [False, False]


def test_markers_of_a_robot_have_fixed_ids_and_a_silent_one_is_grey():
    v = view()
    good_state(v, 0, t=1.0)
    good_state(v, 1, t=1.0)
    good_state(v, 2, t=0.2)
    v.add_status(0, 'world', CELL, (0.5, 0.5), 1.0)
    robots, _ = v.frame()
    array = drawn(robots, frame_id='world', stamp=1.0, avoidance=True,
                  repulsion_radius=0.2, detection_radius=0.3)
    by_ns = {}
    for m in array.markers:
        by_ns.setdefault((m.ns, m.action), set()).add(m.id)
        assert m.header.frame_id == 'world'
    live = set(ROBOT_IDS.values()) - {ROBOT_IDS['obstacle']}
    assert by_ns[('robot_0', Marker.ADD)] == live
    assert by_ns[('robot_1', Marker.ADD)] == live - {2, 3, 4}                      # no cell
    assert ('robot_0', Marker.DELETE) not in by_ns
    # robot 2 is silent: a grey disk, its label and the obstacle's ring; nothing of a live one
    assert by_ns[('robot_2', Marker.ADD)] == {0, 7, 8}
    assert by_ns[('robot_2', Marker.DELETE)] == {1, 2, 3, 4, 5, 6}
    disk = next(m for m in array.markers if m.ns == 'robot_2' and m.id == 0)
    assert disk.color.r == disk.color.g == disk.color.b
    label = next(m for m in array.markers if m.ns == 'robot_2' and m.id == 7)
    assert label.text == '2 (silent)'
    assert by_ns[('density', Marker.ADD)] == {0, 1, 2, 100, 101, 102}
    rings = {m.id: m for m in array.markers if m.ns == 'robot_0' and m.id in (5, 6)}
    centre = np.array([0.5, 0.5])
    for mid, r in ((5, 0.3), (6, 0.2)):        # points relative to the marker's pose
        at = rings[mid].pose.position
        pts = np.array([(p.x + at.x, p.y + at.y) for p in rings[mid].points])
        assert np.allclose(np.hypot(*(pts - centre).T), r)
    off = drawn(robots, frame_id='world', stamp=1.0, avoidance=False,
                repulsion_radius=0.2, detection_radius=0.3)
    assert not {(m.ns, m.id) for m in off.markers} & {('robot_0', 5), ('robot_0', 6)}


def test_outlines_and_colours():
    pts = np.array(circle((1.0, 2.0), 0.5))
    assert np.allclose(np.hypot(pts[:, 0] - 1.0, pts[:, 1] - 2.0), 0.5)
    assert np.allclose(pts[0], pts[-1])
    cov = np.array([[0.09, 0.03], [0.03, 0.04]])
    e = np.array(ellipse((0.0, 0.0), cov, 2.0))
    mahalanobis = np.einsum('ij,jk,ik->i', e, np.linalg.inv(cov), e)
    assert np.allclose(mahalanobis, 4.0)
    colours = [robot_colour(i) for i in range(20)]
    assert len(set(colours)) == 20 and all(0.0 <= c <= 1.0 for rgb in colours for c in rgb)
    assert min(np.abs(np.subtract(colours[i], colours[i + 1])).max() for i in range(19)) > 0.2


@pytest.mark.parametrize('ticks, sim_time, frames, fps', [
    (61, 3.0, 61, 6),          # short: every tick, stretched to 10 s
    (401, 20.0, 400, 20),      # 20 s at 20 frames/s
    (2401, 120.0, 400, 20),    # long: subsampled to 20 s
    (1, 0.0, 1, 1)])
def test_frame_plan_keeps_a_video_between_10_and_20_seconds(ticks, sim_time, frames, fps):
    rows, rate = frame_plan(ticks, sim_time)
    assert (len(rows), rate) == (frames, fps)
    assert rows[0] == 0 and rows[-1] == ticks - 1 and rows == sorted(set(rows))


def test_without_ffmpeg_auto_is_a_gif_and_mp4_is_refused_with_the_reason(monkeypatch):
    import shutil

    from coverage_sim.record.analysis import BagError
    from coverage_sim.view.animation import video_format
    monkeypatch.setattr(shutil, 'which', lambda name: None)
    assert video_format('auto') == 'gif'
    with pytest.raises(BagError, match='needs ffmpeg'):
        video_format('mp4')
    with pytest.raises(ValueError, match='auto, mp4 or gif'):
        video_format('avi')


def test_the_world_drawn_once_gives_the_arrays_a_fresh_drawing_gives():
    v = view()
    for t in (1.0, 1.1, 1.2, 2.0):
        good_state(v, 0, t=t, x=0.4 + t / 10)
        if t < 1.5:
            good_state(v, 1, t=t)
        v.add_status(0, 'world', CELL, (0.5, t / 4), t)
        robots, went_silent = v.frame()
        kwargs = dict(frame_id='world', stamp=t, avoidance=True, repulsion_radius=0.2,
                      detection_radius=0.3)
        fresh = drawn(robots, world=world_markers(DOMAIN, DENSITY, 'world', t), **kwargs)
        reused = drawn(robots, **kwargs)
        assert reused == fresh, t
    assert went_silent == [1]                          # the last array drew robot 1 silent
