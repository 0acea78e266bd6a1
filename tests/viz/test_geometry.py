"""Shapes of the 3D view against hand-worked values and independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viz import geometry as geo


@pytest.mark.parametrize(("cov", "a", "b", "deg"), [
    ([[4.0, 0.0], [0.0, 1.0]], 4.0, 2.0, 0.0),    # axis-aligned: 2 * sqrt(4), 2 * sqrt(1)
    ([[1.0, 0.0], [0.0, 9.0]], 6.0, 2.0, 90.0),   # major axis along y
    # [[5, 4], [4, 5]]: eigenvalues 9 (vector (1, 1)/sqrt 2) and 1 (vector (1, -1)/sqrt 2)
    ([[5.0, 4.0], [4.0, 5.0]], 6.0, 2.0, 45.0),
    ([[5.0, -4.0], [-4.0, 5.0]], 6.0, 2.0, -45.0),
    ([[2.0, 0.0], [0.0, 2.0]], 2.0 * math.sqrt(2.0), 2.0 * math.sqrt(2.0), None),  # a circle: any angle
])
def test_two_sigma_ellipse_hand_worked(cov: list[list[float]], a: float, b: float, deg: float | None) -> None:
    ga, gb, gang = geo.covariance_ellipse(cov, 2.0)
    assert ga == pytest.approx(a, abs=1e-12) and gb == pytest.approx(b, abs=1e-12)
    if deg is not None:
        assert math.degrees(gang) == pytest.approx(deg, abs=1e-9)


def test_ellipse_points_are_on_the_mahalanobis_level_set() -> None:
    cov = np.array([[3.0, 1.2], [1.2, 0.8]])
    a, b, ang = geo.covariance_ellipse(cov, 2.0)
    pts = geo.ellipse_points(10.0, -4.0, a, b, ang, 64) - np.array([10.0, -4.0])
    d2 = np.einsum("ni,ij,nj->n", pts, np.linalg.inv(cov), pts)
    assert np.allclose(d2, 4.0, atol=1e-9)


def test_two_sigma_ellipse_holds_its_monte_carlo_share() -> None:
    """Inside the 2-sigma ellipse of a 2-D Gaussian: 1 - exp(-2) = 86.47 % of the samples."""
    rng = np.random.default_rng(12)
    cov = np.array([[6.0, -2.5], [-2.5, 2.0]])
    a, b, ang = geo.covariance_ellipse(cov, 2.0)
    x = rng.multivariate_normal([0.0, 0.0], cov, size=200_000)
    c, s = math.cos(ang), math.sin(ang)
    u, v = c * x[:, 0] + s * x[:, 1], -s * x[:, 0] + c * x[:, 1]   # into the ellipse's axes
    inside = np.mean((u / a) ** 2 + (v / b) ** 2 <= 1.0)
    assert inside == pytest.approx(1.0 - math.exp(-2.0), abs=0.003)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.01, 100), st.floats(0.01, 100), st.floats(-0.99, 0.99))
def test_semi_axes_squared_are_eigenvalues_times_four(sx: float, sy: float, rho: float) -> None:
    cov = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
    a, b, ang = geo.covariance_ellipse(cov)
    assert a >= b >= 0 and -math.pi / 2 < ang <= math.pi / 2
    assert a * a + b * b == pytest.approx(4 * np.trace(cov), rel=1e-9)
    assert a * a * b * b == pytest.approx(16 * np.linalg.det(cov), rel=1e-6, abs=1e-9)


def test_yaw_quaternion_rotates_x_to_the_heading() -> None:
    qx, qy, qz, qw = geo.yaw_quaternion(math.radians(30))
    # v' = q v q*: for a z rotation, x' = (w^2 - z^2) x, y' = 2 w z x
    assert (qx, qy) == (0.0, 0.0)
    assert qw * qw - qz * qz == pytest.approx(math.cos(math.radians(30)))
    assert 2 * qw * qz == pytest.approx(math.sin(math.radians(30)))


def _tri_normals(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = tri.reshape(-1, 3, 3)
    return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), t.mean(axis=1)


def test_extruded_square_is_closed_with_outward_faces() -> None:
    sq = np.array([[2.0, 3.0], [5.0, 3.0], [5.0, 7.0], [2.0, 7.0]])
    tri = geo.extrude_polygon(sq, 1.5)
    assert tri.shape == ((2 + 2 * 4) * 3, 3)          # 2 top triangles, 2 per wall
    n, centres = _tri_normals(tri)
    area = 0.5 * np.linalg.norm(n, axis=1)
    assert area.sum() == pytest.approx(3 * 4 + 2 * (3 + 4) * 1.5)   # top + walls (no bottom: it sits on z = 0)
    outward = centres - np.array([3.5, 5.0, 0.75])
    assert np.all(np.einsum("ij,ij->i", n, outward) > 0)
    assert set(np.round(tri[:, 2], 9)) == {0.0, 1.5}


def test_diamonds_and_heading_triangle() -> None:
    d = geo.diamonds(np.array([[1.0, 1.0], [4.0, 0.0]]), 0.5, 0.1)
    n, _ = _tri_normals(d)
    assert d.shape == (12, 3) and np.all(n[:, 2] > 0)                  # counter-clockwise, seen from above
    assert 0.5 * np.linalg.norm(n, axis=1).sum() == pytest.approx(2 * 2 * 0.5 * 0.5)   # two squares of diagonal 1
    t = geo.heading_triangle(10.0, 20.0, math.pi / 2, 2.0, 0.0)
    assert t[0, :2] == pytest.approx([10.0, 22.0])                      # the nose points north
    assert geo.diamonds(np.empty((0, 2)), 1.0, 0.0).shape == (0, 3)


def test_hex_rgba() -> None:
    assert geo.hex_rgba("#ff8000", 0.5) == (1.0, 128 / 255, 0.0, 0.5)
    with pytest.raises(ValueError):
        geo.hex_rgba("red")
