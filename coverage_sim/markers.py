"""visualization_msgs markers of the swarm (RViz, Foxglove), from a :class:`SwarmView` frame.

Every robot has the namespace ``robot_<i>`` with fixed ids (:data:`ROBOT_IDS`), so a marker
is replaced in place from one array to the next; a robot that left gets a DELETE for each of
its ids. The density (its centres and 1- and 2-sigma ellipses) is in the namespace
``density``, the domain's boundary in ``domain``. Every marker is in the world frame of the
odometry; a robot's markers carry the stamp of the state (disk, heading) or of the status
(cell, centroid) they show.
"""

from __future__ import annotations

from collections.abc import Sequence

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


def _colour(rgb: Colour, alpha: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))


def _points(points: Sequence[Point], z: float = 0.0) -> list[PointMsg]:
    return [PointMsg(x=float(x), y=float(y), z=z) for x, y in points]


def _marker(ns: str, mid: int, kind: int, frame_id: str, stamp: Time) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp = stamp
    m.ns = ns
    m.id = mid
    m.type = kind
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = LINE_WIDTH
    return m


def robot_markers(robot: RobotFrame, frame_id: str, avoidance: bool,
                  repulsion_radius: float, detection_radius: float) -> list[Marker]:
    """The markers of one robot: disk, heading, label and (avoidance) its two radii from its
    state; its cell, centroid and the line to it from its status, once it has one.
    """
    ns = robot_name(robot.robot_id)
    rgb = robot_colour(robot.robot_id)
    s = robot.state
    stamp = to_time(s.stamp)
    out = []
    disk = _marker(ns, ROBOT_IDS['disk'], Marker.CYLINDER, frame_id, stamp)
    disk.pose.position = PointMsg(x=s.x, y=s.y, z=DISK_HEIGHT / 2)
    disk.scale.x = disk.scale.y = 2 * s.radius
    disk.scale.z = DISK_HEIGHT
    disk.color = _colour(rgb, 0.8)
    out.append(disk)
    heading = _marker(ns, ROBOT_IDS['heading'], Marker.ARROW, frame_id, stamp)
    heading.points = _points([(s.x, s.y), heading_tip(s.x, s.y, s.theta, 1.6 * s.radius)],
                             DISK_HEIGHT + 0.005)
    heading.scale.x, heading.scale.y, heading.scale.z = 0.02, 0.04, 0.04  # shaft, head
    heading.color = _colour((0.1, 0.1, 0.1))
    out.append(heading)
    label = _marker(ns, ROBOT_IDS['label'], Marker.TEXT_VIEW_FACING, frame_id, stamp)
    label.pose.position = PointMsg(x=s.x, y=s.y + 1.3 * s.radius, z=0.05)
    label.scale.z = 0.06
    label.text = str(robot.robot_id)
    label.color = _colour((0.0, 0.0, 0.0))
    out.append(label)
    if avoidance:
        for key, r, alpha in (('detection', detection_radius, 0.35),
                              ('repulsion', repulsion_radius, 0.7)):
            ring = _marker(ns, ROBOT_IDS[key], Marker.LINE_STRIP, frame_id, stamp)
            ring.points = _points(circle((s.x, s.y), r))
            ring.scale.x = LINE_WIDTH / 2
            ring.color = _colour(rgb, alpha)
            out.append(ring)
    if robot.cell is None:
        return out
    c = robot.cell
    cstamp = to_time(c.stamp)
    cell = _marker(ns, ROBOT_IDS['cell'], Marker.LINE_STRIP, frame_id, cstamp)
    cell.points = _points(closed(c.polygon))
    cell.color = _colour(rgb)
    out.append(cell)
    centroid = _marker(ns, ROBOT_IDS['centroid'], Marker.SPHERE, frame_id, cstamp)
    centroid.pose.position = PointMsg(x=c.centroid[0], y=c.centroid[1], z=0.0)
    centroid.scale.x = centroid.scale.y = centroid.scale.z = 0.04
    centroid.color = _colour(rgb)
    out.append(centroid)
    line = _marker(ns, ROBOT_IDS['to_centroid'], Marker.LINE_LIST, frame_id, stamp)
    line.points = _points([(s.x, s.y), c.centroid])
    line.scale.x = LINE_WIDTH / 2
    line.color = _colour(rgb, 0.8)
    out.append(line)
    return out


def delete_markers(robot_id: int, frame_id: str, stamp: Time) -> list[Marker]:
    """A DELETE for every marker id of a robot that left."""
    out = []
    for mid in ROBOT_IDS.values():
        m = _marker(robot_name(robot_id), mid, Marker.CYLINDER, frame_id, stamp)
        m.action = Marker.DELETE
        out.append(m)
    return out


def world_markers(domain: ConvexDomain, density: Density, frame_id: str,
                  stamp: Time) -> list[Marker]:
    """The domain's boundary and the density's centres with their 1- and 2-sigma ellipses."""
    boundary = _marker('domain', 0, Marker.LINE_STRIP, frame_id, stamp)
    boundary.points = _points(closed(domain.vertices))
    boundary.scale.x = 2 * LINE_WIDTH
    boundary.color = _colour((0.0, 0.0, 0.0))
    out = [boundary]
    red = (0.85, 0.1, 0.1)
    for k, (mean, rings) in enumerate(density_rings(density)):
        centre = _marker('density', 100 * k, Marker.SPHERE, frame_id, stamp)
        centre.pose.position = PointMsg(x=float(mean[0]), y=float(mean[1]), z=0.0)
        centre.scale.x = centre.scale.y = centre.scale.z = 0.05
        centre.color = _colour(red)
        out.append(centre)
        for j, ring in enumerate(rings):
            m = _marker('density', 100 * k + 1 + j, Marker.LINE_STRIP, frame_id, stamp)
            m.points = _points(ring)
            m.scale.x = LINE_WIDTH / 2
            m.color = _colour(red, 0.8 / (j + 1))
            out.append(m)
    return out


def swarm_markers(robots: Sequence[RobotFrame], left: Sequence[int], *, frame_id: str,
                  stamp: float, domain: ConvexDomain, density: Density, avoidance: bool,
                  repulsion_radius: float, detection_radius: float) -> MarkerArray:
    """One MarkerArray: the world, every robot's markers, and DELETEs for those that left."""
    now = to_time(stamp)
    markers = world_markers(domain, density, frame_id, now)
    for robot in robots:
        markers.extend(robot_markers(robot, frame_id, avoidance, repulsion_radius,
                                     detection_radius))
    for robot_id in left:
        markers.extend(delete_markers(robot_id, frame_id, now))
    return MarkerArray(markers=markers)
