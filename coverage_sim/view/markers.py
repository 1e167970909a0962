"""visualization_msgs markers of the swarm (RViz, Foxglove), from a :class:`SwarmView` frame.

Every robot has the namespace ``robot_<i>`` with fixed ids (:data:`ROBOT_IDS`), so a marker
is replaced in place from one array to the next; a robot gone silent is a grey disk where it
was last heard, with a grey ring round the obstacle its team keeps clear of (id ``obstacle``),
and a DELETE for its markers of a live robot. The density (its centres and 1- and 2-sigma
ellipses) is in the namespace ``density``, the domain's boundary in ``domain``. Every marker
is in the world frame of the odometry; a robot's markers carry the stamp of the state (disk,
heading) or of the status (cell, centroid) they show.

The markers are plain :class:`~coverage_sim.view.marker_wire.MarkerFields` records, published as
CDR bytes by :func:`~coverage_sim.view.marker_wire.encode_marker_array` (building and converting
rclpy Marker objects cost most of the visualizer's time at N = 100). Circles are drawn
relative to their marker's pose, their points made once per radius; the world's markers
are drawn once and restamped.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

from coverage_agents.core.density import Density
from coverage_agents.core.geometry import ConvexDomain
from coverage_agents.messages.ros_math import split_seconds
from coverage_agents.nodes.ros_common import robot_name
from coverage_sim.view.marker_wire import (
    ARROW,
    CYLINDER,
    DELETE,
    LINE_LIST,
    LINE_STRIP,
    RGBA,
    SPHERE,
    TEXT_VIEW_FACING,
    XYZ,
    MarkerFields,
)
from coverage_sim.view.swarm_view import (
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
             'detection': 5, 'repulsion': 6, 'label': 7, 'obstacle': 8}
#: The ids a live robot has and a silent one has not, and the converse.
LIVE_ONLY = ('heading', 'cell', 'centroid', 'to_centroid', 'detection', 'repulsion')
SILENT_ONLY = ('obstacle',)
#: The colour of a silent robot.
SILENT_GREY = (0.55, 0.55, 0.55)
#: Height of a robot's disk [m] (a flat cylinder) and width of lines [m].
DISK_HEIGHT = 0.02
LINE_WIDTH = 0.01
#: The scale of a line marker (only x, its width, is used) and of a thin line.
_LINE = (LINE_WIDTH, LINE_WIDTH, LINE_WIDTH)
_THIN = (LINE_WIDTH / 2, LINE_WIDTH, LINE_WIDTH)


def _colour(rgb: Colour, alpha: float = 1.0) -> RGBA:
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]), float(alpha))


def _points(points: Sequence[Point], z: float = 0.0) -> list[XYZ]:
    return [(float(x), float(y), z) for x, y in points]


@lru_cache(maxsize=64)
def _ring(radius: float) -> tuple[XYZ, ...]:
    """The points of a circle of ``radius`` about the origin (shared, never modified)."""
    return tuple(_points(circle((0.0, 0.0), radius)))


def robot_markers(robot: RobotFrame, frame_id: str, avoidance: bool,
                  repulsion_radius: float, detection_radius: float) -> list[MarkerFields]:
    """The markers of one robot: disk, heading, label and (avoidance) its two radii from its
    state; its cell, centroid and the line to it from its status, once it has one. Of a
    silent robot: :func:`silent_markers`.
    """
    if robot.silent:
        return silent_markers(robot, frame_id)
    ns = robot_name(robot.robot_id)
    rgb = robot_colour(robot.robot_id)
    s = robot.state
    stamp = split_seconds(s.stamp)
    z_arrow = DISK_HEIGHT + 0.005
    out = [
        MarkerFields(stamp, frame_id, ns, ROBOT_IDS['disk'], CYLINDER,
                     position=(s.x, s.y, DISK_HEIGHT / 2),
                     scale=(2 * s.radius, 2 * s.radius, DISK_HEIGHT), color=_colour(rgb, 0.8)),
        MarkerFields(stamp, frame_id, ns, ROBOT_IDS['heading'], ARROW,
                     scale=(0.02, 0.04, 0.04),            # shaft and head diameter, head length
                     color=_colour((0.1, 0.1, 0.1)),
                     points=_points([(s.x, s.y), heading_tip(s.x, s.y, s.theta, 1.6 * s.radius)],
                                    z_arrow)),
        MarkerFields(stamp, frame_id, ns, ROBOT_IDS['label'], TEXT_VIEW_FACING,
                     position=(s.x, s.y + 1.3 * s.radius, 0.05),
                     scale=(LINE_WIDTH, LINE_WIDTH, 0.06), color=_colour((0.0, 0.0, 0.0)),
                     text=str(robot.robot_id))]
    if robot.revived:
        out += delete_markers(robot.robot_id, frame_id, s.stamp, SILENT_ONLY)
    if avoidance:
        for key, r, alpha in (('detection', detection_radius, 0.35),
                              ('repulsion', repulsion_radius, 0.7)):
            out.append(MarkerFields(stamp, frame_id, ns, ROBOT_IDS[key], LINE_STRIP,
                                    position=(s.x, s.y, 0.0), scale=_THIN,
                                    color=_colour(rgb, alpha), points=_ring(r)))
    if robot.cell is None:
        return out
    c = robot.cell
    cstamp = split_seconds(c.stamp)
    out += [
        MarkerFields(cstamp, frame_id, ns, ROBOT_IDS['cell'], LINE_STRIP, scale=_LINE,
                     color=_colour(rgb), points=_points(closed(c.polygon))),
        MarkerFields(cstamp, frame_id, ns, ROBOT_IDS['centroid'], SPHERE,
                     position=(c.centroid[0], c.centroid[1], 0.0), scale=(0.04, 0.04, 0.04),
                     color=_colour(rgb)),
        MarkerFields(stamp, frame_id, ns, ROBOT_IDS['to_centroid'], LINE_LIST, scale=_THIN,
                     color=_colour(rgb, 0.8), points=_points([(s.x, s.y), c.centroid]))]
    return out


def silent_markers(robot: RobotFrame, frame_id: str) -> list[MarkerFields]:
    """The markers of a silent robot: a grey disk where it was last heard, its label, a grey
    ring round the obstacle its team keeps clear of, and a DELETE for the rest of its ids.
    """
    ns = robot_name(robot.robot_id)
    s = robot.state
    kept = robot.obstacle or s
    stamp = split_seconds(s.stamp)
    return [
        MarkerFields(stamp, frame_id, ns, ROBOT_IDS['disk'], CYLINDER,
                     position=(s.x, s.y, DISK_HEIGHT / 2),
                     scale=(2 * s.radius, 2 * s.radius, DISK_HEIGHT),
                     color=_colour(SILENT_GREY, 0.6)),
        MarkerFields(stamp, frame_id, ns, ROBOT_IDS['label'], TEXT_VIEW_FACING,
                     position=(s.x, s.y + 1.3 * s.radius, 0.05),
                     scale=(LINE_WIDTH, LINE_WIDTH, 0.06), color=_colour((0.3, 0.3, 0.3)),
                     text=f'{robot.robot_id} (silent)'),
        MarkerFields(split_seconds(kept.stamp), frame_id, ns, ROBOT_IDS['obstacle'], LINE_STRIP,
                     position=(kept.x, kept.y, 0.0), scale=_LINE,
                     color=_colour(SILENT_GREY, 0.9), points=_ring(kept.radius)),
        *delete_markers(robot.robot_id, frame_id, s.stamp, LIVE_ONLY)]


def delete_markers(robot_id: int, frame_id: str, stamp: float,
                   names: Sequence[str]) -> list[MarkerFields]:
    """A DELETE for each of the marker ``names`` (keys of :data:`ROBOT_IDS`) of a robot."""
    at = split_seconds(stamp)
    return [MarkerFields(at, frame_id, robot_name(robot_id), ROBOT_IDS[name], CYLINDER, DELETE,
                         scale=_LINE) for name in names]


def world_markers(domain: ConvexDomain, density: Density, frame_id: str,
                  stamp: float = 0.0, drawn_before: int = 0) -> list[MarkerFields]:
    """The domain's boundary and the density's centres with their 1- and 2-sigma ellipses
    (and a DELETE for the markers of components beyond the density's, of the
    ``drawn_before`` a density drawn before had).
    """
    at = split_seconds(stamp)
    out = [MarkerFields(at, frame_id, 'domain', 0, LINE_STRIP,
                        scale=(2 * LINE_WIDTH, LINE_WIDTH, LINE_WIDTH),
                        color=_colour((0.0, 0.0, 0.0)), points=_points(closed(domain.vertices)))]
    red = (0.85, 0.1, 0.1)
    for k, (mean, rings) in enumerate(density_rings(density)):
        out.append(MarkerFields(at, frame_id, 'density', 100 * k, SPHERE,
                                position=(float(mean[0]), float(mean[1]), 0.0),
                                scale=(0.05, 0.05, 0.05), color=_colour(red)))
        out += [MarkerFields(at, frame_id, 'density', 100 * k + 1 + j, LINE_STRIP, scale=_THIN,
                             color=_colour(red, 0.8 / (j + 1)), points=_points(ring))
                for j, ring in enumerate(rings)]
    out += [MarkerFields(at, frame_id, 'density', 100 * k + j, SPHERE, DELETE, scale=_THIN)
            for k in range(len(density.components), drawn_before) for j in range(3)]
    return out


def swarm_markers(robots: Sequence[RobotFrame], *, frame_id: str, stamp: float,
                  world: Sequence[MarkerFields], avoidance: bool, repulsion_radius: float,
                  detection_radius: float) -> list[MarkerFields]:
    """The markers of one MarkerArray: the ``world`` (from :func:`world_markers`, drawn once)
    stamped ``stamp`` and every robot's markers (live or silent).
    """
    at = split_seconds(stamp)
    markers = [m._replace(stamp=at) for m in world]
    for robot in robots:
        markers += robot_markers(robot, frame_id, avoidance, repulsion_radius, detection_radius)
    return markers
