"""Shapes for the 3D view, as plain numpy arrays (no Foxglove types: easy to test).

AOI frame (docs/architecture.md rule 4): x east, y north, metres; z up. Foxglove's 3D panel uses the
same right-handed convention (x forward, y left, z up), so AOI coordinates go in as they are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "hex_rgba", "yaw_quaternion", "covariance_ellipse", "ellipse_points", "circle_points",
    "extrude_polygon", "fan_triangles", "diamonds", "heading_triangle",
]


def hex_rgba(colour: str, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """``"#e8141c"`` -> (r, g, b, a) in [0, 1] (Foxglove's ``Color``)."""
    c = colour.lstrip("#")
    if len(c) != 6:
        raise ValueError(f"colour {colour!r}: expected #rrggbb")
    return int(c[0:2], 16) / 255.0, int(c[2:4], 16) / 255.0, int(c[4:6], 16) / 255.0, float(alpha)


def yaw_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    """A rotation of ``yaw_rad`` about +z (counter-clockwise from +x, AOI headings) as (x, y, z, w)."""
    h = 0.5 * float(yaw_rad)
    return 0.0, 0.0, math.sin(h), math.cos(h)


def covariance_ellipse(cov_xy: np.ndarray | Sequence[Sequence[float]],
                       n_sigma: float = 2.0) -> tuple[float, float, float]:
    """The n-sigma ellipse of a 2-D Gaussian: (semi-major m, semi-minor m, angle of the major axis rad).

    The ellipse is ``{p : p^T C^-1 p = n_sigma^2}``: its semi-axes are ``n_sigma *
    sqrt(lambda)`` for the eigenvalues ``lambda`` of ``C`` (symmetrised, clipped at 0), along
    the eigenvectors. The angle is in (-pi/2, pi/2], counter-clockwise from +x.

    >>> a, b, ang = covariance_ellipse([[5.0, 4.0], [4.0, 5.0]])   # eigenvalues 9 and 1
    >>> round(a, 9), round(b, 9), round(math.degrees(ang), 9)
    (6.0, 2.0, 45.0)
    """
    c = np.asarray(cov_xy, dtype=float).reshape(2, 2)
    c = 0.5 * (c + c.T)
    lam, vec = np.linalg.eigh(c)          # ascending
    lam = np.clip(lam, 0.0, None)
    major = vec[:, 1]
    ang = math.atan2(major[1], major[0])
    if ang <= -math.pi / 2:
        ang += math.pi
    elif ang > math.pi / 2:
        ang -= math.pi
    return n_sigma * math.sqrt(lam[1]), n_sigma * math.sqrt(lam[0]), ang


def ellipse_points(cx: float, cy: float, a: float, b: float, angle_rad: float, n: int = 48) -> np.ndarray:
    """(n, 2) points on the ellipse with centre (cx, cy), semi-axes a, b, major axis at ``angle_rad``."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ca, sa = math.cos(angle_rad), math.sin(angle_rad)
    x, y = a * np.cos(t), b * np.sin(t)
    return np.column_stack([cx + ca * x - sa * y, cy + sa * x + ca * y])


def circle_points(cx: float, cy: float, r: float, n: int = 64) -> np.ndarray:
    """(n, 2) points on a circle (a FOV disk's rim)."""
    return ellipse_points(cx, cy, r, r, 0.0, n)


def fan_triangles(poly_xy: np.ndarray, z: float) -> np.ndarray:
    """(3 (n-2), 3) triangle-list vertices of a convex polygon at height ``z`` (a fan from vertex 0)."""
    p = np.asarray(poly_xy, dtype=float).reshape(-1, 2)
    n = len(p)
    if n < 3:
        return np.empty((0, 3))
    idx = np.array([[0, i, i + 1] for i in range(1, n - 1)]).ravel()
    return np.column_stack([p[idx], np.full(len(idx), float(z))])


def extrude_polygon(poly_xy: np.ndarray, height_m: float) -> np.ndarray:
    """Triangle-list vertices of a convex polygon extruded from z = 0 to ``height_m``: top face and walls.

    Scenario obstacles are convex and counter-clockwise (``protocol.scenario`` refuses
    others), so a fan triangulates the top and each edge gives a wall of two triangles.
    """
    p = np.asarray(poly_xy, dtype=float).reshape(-1, 2)
    if len(p) > 1 and np.allclose(p[0], p[-1]):
        p = p[:-1]
    top = fan_triangles(p, height_m)
    walls = []
    for i in range(len(p)):
        (x0, y0), (x1, y1) = p[i], p[(i + 1) % len(p)]
        walls += [(x0, y0, 0.0), (x1, y1, 0.0), (x1, y1, height_m),
                  (x0, y0, 0.0), (x1, y1, height_m), (x0, y0, height_m)]
    return np.vstack([top, np.asarray(walls, dtype=float).reshape(-1, 3)])


def diamonds(xy: np.ndarray, half_m: float, z: float) -> np.ndarray:
    """Triangle-list vertices of flat diamonds (two triangles each) centred on ``xy`` (k, 2)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return np.empty((0, 3))
    h = float(half_m)
    # E, N, W / E, W, S around each centre
    offs = np.array([[h, 0], [0, h], [-h, 0], [h, 0], [-h, 0], [0, -h]], dtype=float)
    pts = (xy[:, None, :] + offs[None, :, :]).reshape(-1, 2)
    return np.column_stack([pts, np.full(len(pts), float(z))])


def heading_triangle(x: float, y: float, heading_rad: float, size_m: float, z: float) -> np.ndarray:
    """(3, 3) an isosceles triangle pointing along ``heading_rad`` (the paper's target glyph)."""
    body = np.array([[1.0, 0.0], [-0.6, 0.55], [-0.6, -0.55]]) * size_m
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    rot = body @ np.array([[c, s], [-s, c]])
    return np.column_stack([rot[:, 0] + x, rot[:, 1] + y, np.full(3, float(z))])
