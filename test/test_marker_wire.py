"""The MarkerArray encoder of coverage_sim.view.marker_wire against rclpy's own serialization.

Each MarkerFields record is also built, field by field, as a rclpy Marker (the way the
visualizer built them before it published bytes); the encoded array must be that message:
the same length as serialize_message gives and the same message when rclpy reads it back.
"""

import math
import random

import pytest
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Quaternion, Vector3
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import ColorRGBA
from test_wire import same_message
from visualization_msgs.msg import Marker, MarkerArray, MeshFile, UVCoordinate

from coverage_agents.core.density import density_from_config
from coverage_agents.core.geometry import ConvexDomain
from coverage_agents.core.validation import StateBounds
from coverage_sim.view.marker_wire import MarkerFields, Texture, encode_marker_array
from coverage_sim.view.marker_wire import MeshFile as MeshFields
from coverage_sim.view.markers import swarm_markers, world_markers
from coverage_sim.view.swarm_view import SwarmView

DOMAIN = ConvexDomain.rectangle(2.0, 2.0)
DENSITY = density_from_config({'type': 'gaussian_mixture', 'components': [
    {'mean': [0.5, 0.5], 'sigma': 0.2},
    {'mean': [1.5, 1.5], 'covariance': [[0.09, 0.03], [0.03, 0.04]]}]})


def as_rclpy(m):
    """The rclpy Marker with the fields of the MarkerFields ``m``."""
    r = Marker(ns=m.ns, id=m.id, type=m.type, action=m.action, frame_locked=m.frame_locked,
               texture_resource=m.texture_resource, text=m.text, mesh_resource=m.mesh_resource,
               mesh_use_embedded_materials=m.mesh_use_embedded_materials)
    r.header.stamp, r.header.frame_id = Time(sec=m.stamp[0], nanosec=m.stamp[1]), m.frame_id
    r.pose.position = Point(x=m.position[0], y=m.position[1], z=m.position[2])
    r.pose.orientation = Quaternion(x=m.orientation[0], y=m.orientation[1],
                                    z=m.orientation[2], w=m.orientation[3])
    r.scale = Vector3(x=m.scale[0], y=m.scale[1], z=m.scale[2])
    r.color = ColorRGBA(r=m.color[0], g=m.color[1], b=m.color[2], a=m.color[3])
    r.lifetime = Duration(sec=m.lifetime[0], nanosec=m.lifetime[1])
    r.points = [Point(x=x, y=y, z=z) for x, y, z in m.points]
    r.colors = [ColorRGBA(r=c[0], g=c[1], b=c[2], a=c[3]) for c in m.colors]
    r.texture.header.stamp = Time(sec=m.texture.stamp[0], nanosec=m.texture.stamp[1])
    r.texture.header.frame_id, r.texture.format = m.texture.frame_id, m.texture.format
    r.texture.data = list(m.texture.data)
    r.uv_coordinates = [UVCoordinate(u=u, v=v) for u, v in m.uv_coordinates]
    r.mesh_file = MeshFile(filename=m.mesh_file.filename, data=list(m.mesh_file.data))
    return r


def assert_is_rclpys(markers):
    encoded = encode_marker_array(markers)
    reference = MarkerArray(markers=[as_rclpy(m) for m in markers])
    assert same_message(encoded, reference)
    return deserialize_message(encoded, MarkerArray)


def test_every_field_of_jazzys_marker_is_a_field_of_marker_fields():
    # header and pose are split into their parts; everything else has the Marker's name
    names = set(MarkerFields._fields) - {'stamp', 'frame_id', 'position', 'orientation'}
    assert names | {'header', 'pose'} == set(Marker.get_fields_and_field_types())
    assert set(Texture._fields) - {'stamp', 'frame_id'} | {'header'} == set(
        CompressedImage.get_fields_and_field_types())
    assert set(MeshFields._fields) == set(MeshFile.get_fields_and_field_types())
    defaults = MarkerFields((0, 0), '', '', 0, 0)
    assert serialize_message(as_rclpy(defaults)) == serialize_message(Marker())  # rclpy's


def random_text(rng, longest=12):
    return ''.join(rng.choice('abcxyz_/0123456789üé ') for _ in range(rng.randrange(longest)))


def random_marker(rng):
    """A marker with the fields the project sets random, and each of the others random or
    (more often) rclpy's default.
    """
    u = rng.uniform

    def octets():
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 9)))

    fields = dict(position=(u(-5, 5), u(-5, 5), u(-1, 1)), scale=(u(0, 1), u(0, 1), u(0, 1)),
                  color=(rng.random(), rng.random(), rng.random(), rng.random()),
                  points=[(u(-9, 9), u(-9, 9), u(-9, 9)) for _ in range(rng.randrange(6))],
                  text=random_text(rng))
    others = dict(
        orientation=lambda: (u(-1, 1), u(-1, 1), u(-1, 1), u(-1, 1)),
        lifetime=lambda: (rng.randrange(-2**31, 2**31), rng.randrange(10**9)),
        frame_locked=lambda: True,
        colors=lambda: [tuple(rng.random() for _ in range(4)) for _ in range(rng.randrange(4))],
        texture_resource=lambda: random_text(rng),
        texture=lambda: Texture((rng.randrange(2**31), rng.randrange(10**9)), random_text(rng),
                                random_text(rng), octets()),
        uv_coordinates=lambda: [(rng.random(), rng.random()) for _ in range(rng.randrange(4))],
        mesh_resource=lambda: random_text(rng),
        mesh_file=lambda: MeshFields(random_text(rng), octets() if rng.random() < 0.5 else b''),
        mesh_use_embedded_materials=lambda: True)
    fields.update({name: make() for name, make in others.items() if rng.random() < 0.15})
    return MarkerFields((rng.randrange(2**31), rng.randrange(10**9)), random_text(rng),
                        random_text(rng), rng.randrange(-2**31, 2**31), rng.randrange(13),
                        rng.choice((0, 2, 3)), **fields)


@pytest.mark.parametrize('seed', range(40))
def test_markers_with_every_field_set_are_rclpys(seed):
    rng = random.Random(seed)
    assert_is_rclpys([random_marker(rng) for _ in range(rng.randrange(1, 12))])


def test_an_empty_array_and_a_default_marker_are_rclpys():
    assert encode_marker_array([]) == serialize_message(MarkerArray())
    assert_is_rclpys([MarkerFields((0, 0), '', '', 0, 0)])


def swarm(n, seed):
    """A SwarmView of ``n`` robots with random states; most have a cell."""
    rng = random.Random(seed)
    view = SwarmView(frame_id='world', bounds=StateBounds.for_domain(DOMAIN, 10.0, 100.0),
                     stale_after=0.5, team_size=n)
    for i in range(n):
        assert view.add_state(i, f'robot_{i}', 'world', rng.uniform(0.1, 1.9),
                              rng.uniform(0.1, 1.9), rng.uniform(-math.pi, math.pi), 0.1, 0.0,
                              0.08, 1.0 + 0.3 * rng.random())
        if rng.random() < 0.8:
            polygon = [(rng.uniform(0, 2), rng.uniform(0, 2)) for _ in range(rng.randrange(3, 9))]
            assert view.add_status(i, 'world', polygon, (rng.uniform(0, 2), rng.uniform(0, 2)),
                                   1.0 + 0.3 * rng.random())
    return view


@pytest.mark.parametrize('avoidance', [False, True])
def test_the_swarms_arrays_are_rclpys(avoidance):
    """Robots (disk, heading, label, radii, cell, centroid), silent ones (DELETEs), the domain
    and the density's rings, at N = 100.
    """
    view = swarm(100, 5)
    robots, went_silent = view.frame()
    assert len(robots) == 100 and not went_silent
    view.newest += 10.0                            # every robot silent, then robot 7 back
    silent, went_silent = view.frame()
    assert len(went_silent) == 100 and all(r.silent for r in silent)
    assert view.add_state(7, 'robot_7', 'world', 1.0, 1.0, 0.0, 0.0, 0.0, 0.08, view.newest)
    back = next(r for r in view.frame()[0] if r.robot_id == 7)
    assert back.revived and not back.silent
    markers = swarm_markers([*robots, *silent[:50], back], frame_id='world', stamp=2.5,
                            world=world_markers(DOMAIN, DENSITY, 'world'), avoidance=avoidance,
                            repulsion_radius=0.2, detection_radius=0.3)
    array = assert_is_rclpys(markers)
    kinds = {(m.ns, m.type, m.action) for m in array.markers}
    assert ('robot_7', Marker.TEXT_VIEW_FACING, Marker.ADD) in kinds
    assert ('robot_7', Marker.CYLINDER, Marker.DELETE) in kinds
    assert ('robot_42', Marker.LINE_STRIP, Marker.ADD) in kinds        # its obstacle's ring
    assert ('density', Marker.LINE_STRIP, Marker.ADD) in kinds
    assert any(m.points for m in array.markers if m.ns == 'density')
    rings = sum(m.id == 5 and m.action == Marker.ADD for m in array.markers)
    assert rings == (101 if avoidance else 0)                 # the live ones and robot 7


@pytest.mark.parametrize('field, value', [('id', 2**31), ('color', (0.0, 0.0, 1e39, 1.0)),
                                          ('type', 1.5), ('ns', '\ud800')])
def test_a_value_that_does_not_fit_its_field_is_a_value_error_naming_the_marker(field, value):
    good = MarkerFields((1, 2), 'world', 'robot_3', 4, 0)
    encode_marker_array([good])
    for colours in ((), ((0.1, 0.2, 0.3, 0.4),)):      # both the usual and the full layout
        with pytest.raises(ValueError, match=r"marker '.*' id "):
            encode_marker_array([good, good._replace(colors=colours, **{field: value})])
