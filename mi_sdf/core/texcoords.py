"""Texture coordinates and tangents of SDF surfaces, in Mitsuba's conventions.

A hit is textured by the primitive whose surface it lies on
(:meth:`mi_sdf.core.node.Node.tex_frame`: set operations pass the question to the
operand that gives their value, transforms map the answer back). Each
primitive that Mitsuba also has uses Mitsuba's parameterisation of it, so
that a texture looks the same on an SDF as on Mitsuba's shape:

* sphere: Mitsuba's ``sphere`` (u = φ/2π around +z, v = θ/π from +z);
* box: Mitsuba's ``cube`` mesh, face by face;
* half-space: Mitsuba's ``rectangle`` in the plane's frame
  (``mi.Frame3f(normal)``), u = (s·p + 1)/2, v = (t·p + 1)/2;
* capped cylinder side: Mitsuba's ``cylinder`` turned from +z onto +y
  (u = φ/2π, v from the bottom cap to the top one).

Everything else (and the cylinder's caps) gets the cube mapping of the
node's bounding box: the face of the dominant normal axis, projected.
A frame is (uv, dp_du, dp_dv) with dp_du = ∂p/∂u, dp_dv = ∂p/∂v, as
Mitsuba's ``SurfaceInteraction3f`` holds them.
"""

import math

import drjit as dr
import mitsuba as mi

#: Mitsuba's ``cube`` mesh: for the face whose outward normal is
#: sign·e_axis, (u axis, u sign, v axis, v sign) with u = (1 + u sign·q[u
#: axis])/2 on the unit cube q ∈ [-1, 1]³ (read from the mesh's texcoords).
CUBE_FACES = {(0, 1): (1, 1, 2, -1), (0, -1): (1, 1, 2, 1),
              (1, 1): (0, -1, 2, -1), (1, -1): (2, 1, 0, 1),
              (2, 1): (1, 1, 0, 1), (2, -1): (1, -1, 0, 1)}


def sphere(q, radius):
    """Mitsuba's ``sphere`` at ``q`` = p - centre."""
    local = q / radius
    rho = dr.sqrt(dr.square(local.x) + dr.square(local.y))
    phi = dr.atan2(local.y, local.x)
    phi = dr.select(phi < 0, phi + 2 * math.pi, phi)
    theta = dr.safe_acos(dr.clip(local.z / dr.maximum(dr.norm(local), 1e-30), -1, 1))
    uv = mi.Point2f(phi * dr.inv_two_pi, theta * dr.inv_pi)
    dp_du = mi.Vector3f(-local.y, local.x, 0.0) * (2 * math.pi * radius)
    pole = rho <= 0
    inv_rho = 1.0 / dr.select(pole, 1.0, rho)
    dp_dv = dr.select(pole, mi.Vector3f(1.0, 0.0, 0.0),
                      mi.Vector3f(local.z * local.x * inv_rho, local.z * local.y * inv_rho, -rho))
    return uv, dp_du, dp_dv * (math.pi * radius)


def cube(q, half, n):
    """Mitsuba's ``cube`` scaled to half-extents ``half``, at ``q`` = p -
    centre, on the face that the normal ``n`` points out of (its dominant
    axis)."""
    a = dr.abs(n)
    axis = dr.select((a.x >= a.y) & (a.x >= a.z), 0, dr.select(a.y >= a.z, 1, 2))
    u, v = mi.Float(0.0), mi.Float(0.0)
    dp_du, dp_dv = mi.Vector3f(0.0), mi.Vector3f(0.0)
    for (k, sign), (ua, us, va, vs) in CUBE_FACES.items():
        on = (axis == k) & ((n[k] >= 0) == (sign > 0))
        u = dr.select(on, 0.5 + 0.5 * us * q[ua] / half[ua], u)
        v = dr.select(on, 0.5 + 0.5 * vs * q[va] / half[va], v)
        # p moves by 2·half (the face's width) as u goes from 0 to 1.
        dp_du = dr.select(on, _axis(ua, 2.0 * us * half[ua]), dp_du)
        dp_dv = dr.select(on, _axis(va, 2.0 * vs * half[va]), dp_dv)
    return mi.Point2f(u, v), dp_du, dp_dv


def plane(p, n):
    """Mitsuba's ``rectangle`` turned to face ``n`` (unit): its local x, y
    are ``mi.Frame3f(n)``'s s, t."""
    frame = mi.Frame3f(n)
    uv = mi.Point2f(0.5 * (dr.dot(p, frame.s) + 1.0), 0.5 * (dr.dot(p, frame.t) + 1.0))
    return uv, frame.s * 2.0, frame.t * 2.0


def cylinder_side(q, radius, half_height):
    """Mitsuba's ``cylinder`` (axis +z from 0 to its length) turned onto +y
    (local z -> y, local y -> -z) and spanning y = ±half_height, at ``q`` =
    p - centre."""
    phi = dr.atan2(-q.z, q.x)
    phi = dr.select(phi < 0, phi + 2 * math.pi, phi)
    uv = mi.Point2f(phi * dr.inv_two_pi, (q.y + half_height) / (2.0 * half_height))
    # (-ly, lx, 0)·2π·radius in the cylinder's frame, turned onto y.
    rho = dr.maximum(dr.sqrt(dr.square(q.x) + dr.square(q.z)), 1e-30)
    dp_du = mi.Vector3f(q.z, 0.0, -q.x) * (2 * math.pi * radius / rho)
    return uv, dp_du, mi.Vector3f(0.0, 2.0 * half_height, 0.0)


def mapping_box(bbox):
    """(centre, half-extents) of the fallback's cube: the scalar bounding
    box ``bbox``, an unbounded or flat axis counting as [-1, 1]."""
    centre, half = [], []
    for i in range(3):
        lo, hi = bbox.min[i], bbox.max[i]
        finite = math.isfinite(lo) and math.isfinite(hi) and hi > lo
        centre.append(0.5 * (lo + hi) if finite else 0.0)
        half.append(0.5 * (hi - lo) if finite else 1.0)
    return centre, half


def _axis(k, length):
    return mi.Vector3f(*(length if j == k else 0.0 for j in range(3)))
