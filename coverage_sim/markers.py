"""visualization_msgs markers of the swarm (RViz, Foxglove), from a :class:`SwarmView` frame.

Every robot has the namespace ``robot_<i>`` with fixed ids (:data:`ROBOT_IDS`), so a marker
is replaced in place from one array to the next; a robot that left gets a DELETE for each of
its ids. The density (its centres and 1- and 2-sigma ellipses) is in the namespace
``density``, the domain's boundary in ``domain``. Every marker is in the world frame of the
odometry; a robot's markers carry the stamp of the state (disk, heading) or of the status
(cell, centroid) they show.

Building a rclpy Marker costs about 50 us, so a caller that publishes repeatedly passes a
:data:`MarkerCache`: each ns/id's Marker object is then made once and updated in place.
Circles are drawn relative to their marker's pose, their points made once per radius.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point as PointMsg
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from coverage_agents.density import Density
from coverage_agents.geometry import ConvexDomain
from coverage_agents.ros_common import robot_name, to_time
from coverage_sim.swarm_view import (
    Colour,
    Point,
    RobotFrame,
    circle,
    closed,
    density_rings,
    heading_tip,
    robot_colour,
)

#: Marker ids inside a robot's namespace.
ROBOT_IDS = {'disk': 0, 'heading': 1, 'cell': 2, 'centroid': 3, 'to_centroid': 4,
             'detection': 5, 'repulsion': 6, 'label': 7}
#: Height of a robot's disk [m] (a flat cylinder) and width of lines [m].
DISK_HEIGHT = 0.02
LINE_WIDTH = 0.01
#: Marker objects by (ns, id), reused from one array to the next.
MarkerCache = dict[tuple[str, int], Marker]


def _colour(rgb: Colour, alpha: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))


def _points(points: Sequence[Point], z: float = 0.0) -> list[PointMsg]:
    return [PointMsg(x=float(x), y=float(y), z=z) for x, y in points]


@lru_cache(maxsize=64)
def _ring(radius: float) -> tuple[PointMsg, ...]:
    """The points of a circle of ``radius`` about the origin (shared, never modified)."""
    return tuple(_points(circle((0.0, 0.0), radius)))


def _marker(ns: str, mid: int, kind: int, frame_id: str, stamp: Time,
            cache: MarkerCache | None) -> Marker:
    """The Marker ns/id (from ``cache`` if it holds one), reset to an ADD of ``kind``."""
    m = cache.get((ns, mid)) if cache is not None else None
    if m is None:
        m = Marker()
        m.ns = ns
        m.id = mid
        m.pose.orientation.w = 1.0
        if cache is not None:
            cache[(ns, mid)] = m
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.type = kind
    m.action = Marker.ADD
    m.scale.x = m.scale.y = m.scale.z = LINE_WIDTH
    return m


def robot_markers(robot: RobotFrame, frame_id: str, avoidance: bool,
                  repulsion_radius: float, detection_radius: float,
                  cache: MarkerCache | None = None) -> list[Marker]:
    """The markers of one robot: disk, heading, label and (avoidance) its two radii from its
    state; its cell, centroid and the line to it from its status, once it has one.
    """
    ns = robot_name(robot.robot_id)
    rgb = robot_colour(robot.robot_id)
    s = robot.state
    stamp = to_time(s.stamp)
    out = []
    disk = _marker(ns, ROBOT_IDS['disk'], Marker.CYLINDER, frame_id, stamp, cache)
    disk.pose.position = PointMsg(x=s.x, y=s.y, z=DISK_HEIGHT / 2)
    disk.scale.x = disk.scale.y = 2 * s.radius
    disk.scale.z = DISK_HEIGHT
    disk.color = _colour(rgb, 0.8)
    out.append(disk)
    heading = _marker(ns, ROBOT_IDS['heading'], Marker.ARROW, frame_id, stamp, cache)
    heading.points = _points([(s.x, s.y), heading_tip(s.x, s.y, s.theta, 1.6 * s.radius)],
                             DISK_HEIGHT + 0.005)
    heading.scale.x, heading.scale.y, heading.scale.z = 0.02, 0.04, 0.04  # shaft, head
    heading.color = _colour((0.1, 0.1, 0.1))
    out.append(heading)
    label = _marker(ns, ROBOT_IDS['label'], Marker.TEXT_VIEW_FACING, frame_id, stamp, cache)
    label.pose.position = PointMsg(x=s.x, y=s.y + 1.3 * s.radius, z=0.05)
    label.scale.z = 0.06
    label.text = str(robot.robot_id)
    label.color = _colour((0.0, 0.0, 0.0))
    out.append(label)
    if avoidance:
        for key, r, alpha in (('detection', detection_radius, 0.35),
                              ('repulsion', repulsion_radius, 0.7)):
            ring = _marker(ns, ROBOT_IDS[key], Marker.LINE_STRIP, frame_id, stamp, cache)
            ring.pose.position = PointMsg(x=s.x, y=s.y, z=0.0)
            ring.points = list(_ring(r))
            ring.scale.x = LINE_WIDTH / 2
            ring.color = _colour(rgb, alpha)
            out.append(ring)
    if robot.cell is None:
        return out
    c = robot.cell
    cstamp = to_time(c.stamp)
    cell = _marker(ns, ROBOT_IDS['cell'], Marker.LINE_STRIP, frame_id, cstamp, cache)
    cell.points = _points(closed(c.polygon))
    cell.color = _colour(rgb)
    out.append(cell)
    centroid = _marker(ns, ROBOT_IDS['centroid'], Marker.SPHERE, frame_id, cstamp, cache)
    centroid.pose.position = PointMsg(x=c.centroid[0], y=c.centroid[1], z=0.0)
    centroid.scale.x = centroid.scale.y = centroid.scale.z = 0.04
    centroid.color = _colour(rgb)
    out.append(centroid)
    line = _marker(ns, ROBOT_IDS['to_centroid'], Marker.LINE_LIST, frame_id, stamp, cache)
    line.points = _points([(s.x, s.y), c.centroid])
    line.scale.x = LINE_WIDTH / 2
    line.color = _colour(rgb, 0.8)
    out.append(line)
    return out


def delete_markers(robot_id: int, frame_id: str, stamp: Time,
                   cache: MarkerCache | None = None) -> list[Marker]:
    """A DELETE for every marker id of a robot that left (its markers leave the ``cache``)."""
    out = []
    for mid in ROBOT_IDS.values():
        if cache is not None:
            cache.pop((robot_name(robot_id), mid), None)
        m = _marker(robot_name(robot_id), mid, Marker.CYLINDER, frame_id, stamp, None)
        m.action = Marker.DELETE
        out.append(m)
    return out


def world_markers(domain: ConvexDomain, density: Density, frame_id: str,
                  stamp: Time, cache: MarkerCache | None = None) -> list[Marker]:
    """The domain's boundary and the density's centres with their 1- and 2-sigma ellipses
    (with a ``cache`` that holds them, meant for one domain and density: those, restamped).
    """
    if cache is not None and ('domain', 0) in cache:
        kept = [m for (ns, _), m in cache.items() if ns in ('domain', 'density')]
        for m in kept:
            m.header.frame_id = frame_id
            m.header.stamp = stamp
        return kept
    boundary = _marker('domain', 0, Marker.LINE_STRIP, frame_id, stamp, cache)
    boundary.points = _points(closed(domain.vertices))
    boundary.scale.x = 2 * LINE_WIDTH
    boundary.color = _colour((0.0, 0.0, 0.0))
    out = [boundary]
    red = (0.85, 0.1, 0.1)
    for k, (mean, rings) in enumerate(density_rings(density)):
        centre = _marker('density', 100 * k, Marker.SPHERE, frame_id, stamp, cache)
        centre.pose.position = PointMsg(x=float(mean[0]), y=float(mean[1]), z=0.0)
        centre.scale.x = centre.scale.y = centre.scale.z = 0.05
        centre.color = _colour(red)
        out.append(centre)
        for j, ring in enumerate(rings):
            m = _marker('density', 100 * k + 1 + j, Marker.LINE_STRIP, frame_id, stamp, cache)
            m.points = _points(ring)
            m.scale.x = LINE_WIDTH / 2
            m.color = _colour(red, 0.8 / (j + 1))
            out.append(m)
    return out


def swarm_markers(robots: Sequence[RobotFrame], left: Sequence[int], *, frame_id: str,
                  stamp: float, domain: ConvexDomain, density: Density, avoidance: bool,
                  repulsion_radius: float, detection_radius: float,
                  cache: MarkerCache | None = None) -> MarkerArray:
    """One MarkerArray: the world, every robot's markers, and DELETEs for those that left
    (``cache``: reuse the Marker objects of earlier calls; see the module docstring).
    """
    now = to_time(stamp)
    markers = world_markers(domain, density, frame_id, now, cache)
    for robot in robots:
        markers.extend(robot_markers(robot, frame_id, avoidance, repulsion_radius,
                                     detection_radius, cache))
    for robot_id in left:
        markers.extend(delete_markers(robot_id, frame_id, now, cache))
    return MarkerArray(markers=markers)
