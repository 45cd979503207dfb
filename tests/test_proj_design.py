"""The design structure's normals, incidence and box edges (projection.design), against independent constructions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from geometry.structures import face_normal, face_point, round_point
from projection.design import along_box_edge, design_normals, edge_distance_m, oblique

PIER = BoxSpec(type="box", width_m=2.0, depth_m=1.2, height_m=4.0, rotation_deg=20.0)


@pytest.mark.parametrize("face", ["north", "east", "south", "west"])
def test_box_normals_are_the_faces_normals(face):
    points = face_point(PIER, face, np.linspace(0.05, 1.1, 7), np.full(7, 1.5))
    assert np.allclose(design_normals(PIER, points), face_normal(PIER, face), atol=1e-12)


def test_frustum_normals_are_perpendicular_to_the_wall():
    """The normal is perpendicular to the wall's slope line (a numeric derivative along the height)."""
    tower = FrustumSpec(type="frustum", base_radius_m=3.0, top_radius_m=1.6, height_m=100.0)
    azimuth, height = np.array([10.0, 130.0, 250.0]), np.array([5.0, 50.0, 90.0])
    slope = round_point(tower, azimuth, height + 1e-3) - round_point(tower, azimuth, height - 1e-3)
    normals = design_normals(tower, round_point(tower, azimuth, height))
    assert np.allclose(np.sum(normals * slope, axis=1), 0.0, atol=1e-12)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert np.all(normals[:, 2] > 0)  # the wall leans in: its normal looks up
    cylinder = CylinderSpec(type="cylinder", base_radius_m=1.75, height_m=3.0)
    assert np.allclose(design_normals(cylinder, round_point(cylinder, azimuth, height / 40))[:, 2], 0.0)


def test_incidence_is_measured_against_the_design_face():
    """A camera 0.8 m off the south face, 30 degrees round its east edge, sees the east face at 60 degrees."""
    pier = BoxSpec(type="box", width_m=2.0, depth_m=1.2, height_m=4.0)
    edge = np.array([1.0, -0.6, 1.5])
    turn = math.radians(30.0)
    camera = edge + 0.8 * (math.cos(turn) * np.array([0.0, -1.0, 0.0]) + math.sin(turn) * np.array([1.0, 0.0, 0.0]))
    on_east = face_point(pier, "east", np.array([0.0001]), np.array([1.5]))
    on_south = face_point(pier, "south", np.array([1.9999]), np.array([1.5]))
    assert oblique(pier, on_east, camera, 55.0).tolist() == [True]    # 60 degrees off square-on
    assert oblique(pier, on_east, camera, 65.0).tolist() == [False]
    assert oblique(pier, on_south, camera, 35.0).tolist() == [False]  # 30 degrees


def test_edge_distance_and_cracks_along_an_edge():
    along = face_point(PIER, "south", np.full(20, 0.01), np.linspace(1.0, 1.5, 20))   # 1 cm from the edge
    across = face_point(PIER, "south", np.linspace(0.01, 0.5, 20), np.full(20, 1.2))  # leaves the edge
    assert np.allclose(edge_distance_m(PIER, along), 0.01, atol=1e-9)
    assert along_box_edge(PIER, along, band_m=0.03)
    assert not along_box_edge(PIER, across, band_m=0.03)
    assert not along_box_edge(CylinderSpec(type="cylinder", base_radius_m=1.75, height_m=3.0), along, 0.03)
    assert not along_box_edge(None, along, 0.03)
