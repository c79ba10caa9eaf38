"""Numpy ground truth for the tests: surface samplers, inside predicates and
brute-force distances, written independently of the Dr.Jit formulas."""

import mitsuba as mi
import numpy as np


def _points(pts):
    return mi.Point3f(*(np.ascontiguousarray(pts[:, i], dtype=np.float32) for i in range(3)))


def _rows(v):
    return np.stack([np.array(v[i]) for i in range(3)], axis=1).astype(np.float64)


def evaluate(node, pts):
    """node.eval at an (N, 3) numpy array -> (N,) numpy array."""
    return np.array(node.eval(_points(pts)), dtype=np.float64)


def gradient(node, pts):
    return _rows(node.grad(_points(pts)))


def normal(node, pts):
    return _rows(node.normal(_points(pts)))


def brute_distance(queries, surface, chunk=64):
    """Distance from each query to the nearest surface sample."""
    out = np.empty(len(queries))
    for i in range(0, len(queries), chunk):
        q = queries[i:i + chunk]
        # |q - s|² = |q|² - 2 q·s + |s|², without an (n, m, 3) temporary.
        d2 = (q * q).sum(1)[:, None] - 2 * q @ surface.T + (surface * surface).sum(1)[None]
        out[i:i + chunk] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return out


def unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def sample_sphere(rng, n, r=1.0, c=(0, 0, 0)):
    return unit(rng, n) * r + np.array(c)


def sample_box(rng, n, h):
    h = np.array(h, dtype=float)
    p = rng.uniform(-1, 1, size=(n, 3)) * h
    axis = rng.integers(0, 3, size=n)
    side = rng.choice([-1.0, 1.0], size=n)
    p[np.arange(n), axis] = side * h[axis]
    return p


def sample_revolved(rng, n, profile):
    """Surface of revolution around y from a 2D (radius, y) polyline sampler."""
    rho, y = profile(rng, n)
    th = rng.uniform(0, 2 * np.pi, size=n)
    return np.stack([rho * np.cos(th), y, rho * np.sin(th)], axis=1)


def segment_profile(pieces):
    """Sampler of a 2D polyline made of segments ((r0, y0), (r1, y1)), weighted
    by length x mean radius (area of revolution)."""
    pieces = [(np.array(a, float), np.array(b, float)) for a, b in pieces]
    w = np.array([np.linalg.norm(b - a) * (a[0] + b[0] + 1e-3) for a, b in pieces])
    w /= w.sum()

    def profile(rng, n):
        k = rng.choice(len(pieces), size=n, p=w)
        t = rng.uniform(size=n)
        a = np.array([pieces[i][0] for i in k])
        b = np.array([pieces[i][1] for i in k])
        pt = a + (b - a) * t[:, None]
        return pt[:, 0], pt[:, 1]
    return profile


def sample_torus(rng, n, R, r):
    th, ph = rng.uniform(0, 2 * np.pi, size=(2, n))
    rho = R + r * np.cos(ph)
    return np.stack([rho * np.cos(th), r * np.sin(ph), rho * np.sin(th)], axis=1)


def sample_octahedron(rng, n, s):
    u = rng.dirichlet([1, 1, 1], size=n) * s
    return u * rng.choice([-1.0, 1.0], size=(n, 3))


def segment_distance(p, a, b):
    a, b = np.array(a, float), np.array(b, float)
    ba = b - a
    t = np.clip(((p - a) @ ba) / (ba @ ba), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ba), axis=1)


def sample_capsule(rng, n, a, b, r):
    """Random points pushed onto the capsule surface along the direction
    from their closest point on the segment."""
    a, b = np.array(a, float), np.array(b, float)
    ba = b - a
    x = a + rng.uniform(-0.3, 1.3, size=(n, 1)) * ba + unit(rng, n) * r
    t = np.clip(((x - a) @ ba) / (ba @ ba), 0, 1)
    c = a + t[:, None] * ba
    u = (x - c) / np.linalg.norm(x - c, axis=1, keepdims=True)
    return c + r * u
