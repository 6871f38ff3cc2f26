"""Objects of the synthetic scenes, each a few primitives: trees, tree masses, bushes, hedges, walls,
fences and cars. Every function adds its primitives to a scene builder (``b.box``,
``b.cylinder``, ``b.ellipsoid``) with colours drawn from ``rng``. A builder for the mesh engine
(``b.detail`` set) gets leaf clusters instead of foliage ellipsoids and cars of body, glass and
wheels (:mod:`.shapes`), from the same numbers drawn from ``rng``.
"""

from __future__ import annotations

import numpy as np

from . import shapes
from .geometry import Builder
from .materials import CAR_BODY, CAR_CABIN, CAR_PAINTS, FENCE, FOLIAGE, HEDGE, TRUNK, WALL, jitter


def tree(b: Builder, rng, x, y):
    trunk_h = rng.uniform(1.8, 3.2)
    radius = rng.uniform(1.2, 2.6)
    b.cylinder(x, y, rng.uniform(0.12, 0.25), 0.0, trunk_h + radius * 0.5, TRUNK, jitter(rng, (0.30, 0.22, 0.15), 0.2))
    _foliage(b, (x, y, trunk_h + radius * 0.9), (radius, radius, radius * rng.uniform(0.9, 1.4)), leaf_colour(rng),
             (rng.uniform(0, 100), 0, 0, 0))


def _foliage(b: Builder, centre, radii, colour, param):
    """An ellipsoid of leaves, or a cluster of leaf blobs on the mesh engine's builder."""
    if b.detail is None:
        b.ellipsoid(centre, radii, FOLIAGE, colour, param)
    else:
        shapes.leaf_cluster(b, centre, radii, FOLIAGE, colour, param)


def leaf_colour(rng):
    return jitter(rng, (0.15, 0.30, 0.08), 0.25)


def bush(b: Builder, rng, x, y, size):
    """A bush: 2-5 overlapping ellipsoids sitting on the ground, ``size`` metres across."""
    colour = leaf_colour(rng)
    obj = rng.uniform(0, 100)
    for _ in range(int(rng.integers(2, 6))):
        r = size * rng.uniform(0.3, 0.55)
        cx, cy = x + rng.uniform(-0.5, 0.5) * size, y + rng.uniform(-0.3, 0.3) * size
        _foliage(b, (cx, cy, r * rng.uniform(0.5, 0.9)), (r * rng.uniform(1.0, 1.4), r, r * rng.uniform(0.7, 1.1)),
                 jitter(rng, colour, 0.08), (obj + rng.uniform(0, 3), 0, 0, 0))


def tree_mass(b: Builder, rng, x, y, big=False):
    """A group of trees whose canopies merge and come down low: 1-3 trunks, 3-7 overlapping
    ellipsoids from about 0.5 m above the ground up to 6-14 m."""
    colour = leaf_colour(rng)
    obj = rng.uniform(0, 100)
    extent = rng.uniform(6, 16) if big else rng.uniform(4, 9)
    top = rng.uniform(6, 14) if big else rng.uniform(4.5, 9)
    for _ in range(int(rng.integers(1, 4))):
        b.cylinder(x + rng.uniform(-0.3, 0.3) * extent, y + rng.uniform(-1, 1), rng.uniform(0.12, 0.3), 0.0, top * 0.6,
                   TRUNK, jitter(rng, (0.30, 0.22, 0.15), 0.2))
    for i in range(int(rng.integers(3, 8))):
        rx = extent * rng.uniform(0.2, 0.35)
        rz = top * rng.uniform(0.25, 0.45)
        cz = rng.uniform(rz + 0.3, max(rz + 0.4, top - rz))
        _foliage(b, (x + rng.uniform(-0.5, 0.5) * extent, y + rng.uniform(-1.5, 1.5), cz), (rx, rx * rng.uniform(0.8, 1.2), rz),
                 jitter(rng, colour, 0.1), (obj + i * 0.37, 0, 0, 0))


def hedge(b: Builder, rng, x0, x1, y0, y1, height):
    """A clipped hedge (a box, leaf-textured), in pieces of a few metres with slightly varying tops."""
    colour = leaf_colour(rng) * np.array([1.0, 1.05, 1.2])
    x = x0
    while x < x1:
        xe = min(x1, x + rng.uniform(2.5, 6.0))
        h = height * rng.uniform(0.93, 1.07)
        b.box((x, y0, 0.0), (xe, y1, h), HEDGE, jitter(rng, colour, 0.05), (rng.uniform(0, 100), 0, 0, 0))
        x = xe


def wall(b: Builder, rng, x0, x1, y0, y1, height):
    """A low garden wall, rendered (style 0) or brick (style 1)."""
    brick = rng.random() < 0.5
    colour = jitter(rng, (0.58, 0.30, 0.22) if brick else (0.62, 0.60, 0.56), 0.1)
    b.box((x0, y0, 0.0), (x1, y1, height), WALL, colour, (0, 0, float(brick), 0))


def fence(b: Builder, rng, x0, x1, y0, y1, height):
    """A wooden board fence (thin box) with posts."""
    colour = jitter(rng, (0.45, 0.33, 0.22) if rng.random() < 0.6 else (0.55, 0.55, 0.52), 0.15)
    b.box((x0, y0, 0.0), (x1, y1, height), FENCE, colour)


def car(b: Builder, rng, x, y_c, length, speed):
    width = rng.uniform(1.65, 1.9)
    paint = jitter(rng, CAR_PAINTS[rng.integers(len(CAR_PAINTS))], 0.05)
    body_top = rng.uniform(0.85, 1.0)
    if b.detail is not None:
        cabin_h, inset = rng.uniform(0.45, 0.6), length * rng.uniform(0.18, 0.28)
        heading = 1.0 if y_c < 0 else -1.0  # right-hand traffic: facing +X right of the centre line
        shapes.car(b, x, y_c, length, width, body_top, cabin_h, inset, paint, speed, heading)
        return
    b.box((x, y_c - width / 2, 0.18), (x + length, y_c + width / 2, body_top), CAR_BODY, paint, speed=speed)
    cabin_h = rng.uniform(0.45, 0.6)
    inset = length * rng.uniform(0.18, 0.28)
    b.box((x + inset, y_c - width / 2 + 0.1, body_top), (x + length - inset * 0.8, y_c + width / 2 - 0.1, body_top + cabin_h),
          CAR_CABIN, paint, speed=speed)
