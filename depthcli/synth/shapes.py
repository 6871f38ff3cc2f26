"""Triangle-mesh objects of the mesh engine's scenes: cars, vans and trucks with bodies, glass and
wheels; leaf clusters for trees and bushes; people and cyclists; poles and signs along the drive.

Each function adds mesh parts (:meth:`.geometry.Builder.mesh`; one primitive id each, with its own
material) to a builder, drawing its details from ``d``, the builder's detail generator, so the
street itself (drawn from the scene's generator by :mod:`.scene` and :mod:`.props`) stays the same.
Objects are modelled facing +X and mirrored for ``heading = -1``. World metres, X along the road.
"""

from __future__ import annotations

import numpy as np

from . import meshes
from .geometry import Builder
from .materials import CAR_BODY, GLASS, PERSON, POLE, SIGN, SIGN_COLOURS, TYRE, jitter

TYRE_COLOUR = (0.03, 0.03, 0.035)
RIM_COLOUR = (0.45, 0.46, 0.48)
GLASS_COLOUR = (0.05, 0.06, 0.07)
REAR_LAMP, HEAD_LAMP = (0.7, 0.12, 0.08), (0.85, 0.85, 0.78)
LEAF_BLOB_SUBDIVISIONS = 0  #: leaf blobs are icosahedra (20 triangles), smooth shaded
MAX_LEAF_BLOBS = 64
SHELL = 0.7  #: leaf blob centres lie this far out along the foliage ellipsoid's radii
LEAF_COVER = 1.3  #: blob discs cover the shell about this many times
SKIN = np.array([[0.75, 0.55, 0.42], [0.55, 0.38, 0.27], [0.33, 0.22, 0.15], [0.85, 0.68, 0.56]])
CLOTHES = np.array([[0.08, 0.08, 0.10], [0.15, 0.20, 0.40], [0.45, 0.45, 0.47], [0.60, 0.15, 0.12],
                    [0.75, 0.72, 0.65], [0.20, 0.30, 0.18], [0.85, 0.85, 0.85], [0.35, 0.25, 0.18]])


def _place(soup: tuple, x0: float, length: float, heading: float, y_c: float = 0.0) -> tuple:
    """Local ``(s along the object from its rear, y across, z)`` -> world: ``x = x0 + s`` facing +X, or mirrored
    within ``[x0, x0 + length]`` facing -X (winding and normals mirrored too, so they stay outward)."""
    t, n = (a.astype(np.float64) for a in soup)
    t[..., 1] += y_c
    if heading > 0:
        t[..., 0] += x0
        return t.astype(np.float32), n.astype(np.float32)
    t[..., 0] = x0 + length - t[..., 0]
    n[..., 0] = -n[..., 0]
    return t[:, [0, 2, 1]].astype(np.float32), n[:, [0, 2, 1]].astype(np.float32)


def _slab(s0, s1, y_half, z0, z1, s0_top=None, s1_top=None, y_half_top=None, z1_front=None, faces=meshes.HEX_FACES):
    """A tapered box in local coordinates: bottom ``[s0, s1] x [-y_half, y_half]`` at ``z0``, top
    ``[s0_top, s1_top] x [-y_half_top, y_half_top]`` at ``z1`` (the front edge at ``z1_front``)."""
    s0_top = s0 if s0_top is None else s0_top
    s1_top = s1 if s1_top is None else s1_top
    y_half_top = y_half if y_half_top is None else y_half_top
    z1_front = z1 if z1_front is None else z1_front
    c = np.zeros((8, 3))
    for i in range(8):
        top, front, left = bool(i & 4), bool(i & 1), bool(i & 2)
        c[i, 0] = (s1_top if front else s0_top) if top else (s1 if front else s0)
        c[i, 1] = (y_half_top if top else y_half) * (1 if left else -1)
        c[i, 2] = (z1_front if front else z1) if top else z0
    return meshes.hexahedron(c, faces)


def _wheels(positions_s, radius, y_half, width):
    """Tyres and rims (in local coordinates) of wheels at ``positions_s`` on both sides, axles along Y."""
    tyres, rims = [], []
    for s in positions_s:
        for side in (-1, 1):
            y_out, y_in = side * (y_half + 0.02), side * (y_half + 0.02 - width)
            tyres.append(meshes.cylinder((s, y_in, radius), (s, y_out, radius), radius, 14))
            rims.append(meshes.cylinder((s, y_out - side * 0.01, radius), (s, y_out + side * 0.005, radius), radius * 0.55, 10))
    return meshes.concat(*tyres), meshes.concat(*rims)


def _add(b: Builder, soup, x0, length, heading, y_c, material, colour, speed, param=(0, 0, 0, 0)):
    t, n = _place(soup, x0, length, heading, y_c)
    b.mesh(t, n, material, colour, param, speed)


def _lamps(length, y_half, z):
    """Rear and front lamps (local coordinates), a little proud of the body's ends."""
    def pair(s0, s1, half_width, height):
        return meshes.concat(*[meshes.box((s0, side * y_half * 0.62 - half_width, z),
                                          (s1, side * y_half * 0.62 + half_width, z + height)) for side in (-1, 1)])

    return pair(-0.01, 0.02, 0.14, 0.12), pair(length - 0.02, length + 0.01, 0.15, 0.1)


def car(b: Builder, x, y_c, length, width, body_top, cabin_h, inset, paint, speed, heading):
    """A car, van or (oncoming only) truck occupying ``[x, x + length]`` (a truck longer), centred on ``y_c``."""
    d = b.detail
    kind = d.random()
    if kind < 0.15:
        return _van(b, x, y_c, length, width, paint, speed, heading)
    if kind < 0.3 and speed < 0:
        return _truck(b, x, y_c, length * d.uniform(1.6, 2.0), paint, speed, heading)
    yh = width / 2
    radius = d.uniform(0.30, 0.34)
    clearance = radius * 0.85
    body = _slab(0, length, yh, clearance, body_top, 0.08, length - 0.1, yh - 0.04, body_top - d.uniform(0.05, 0.12))
    rear_inset, front_inset = inset * 0.8, inset
    top0, top1 = rear_inset + d.uniform(0.15, 0.35), length - front_inset - d.uniform(0.45, 0.7)
    glass = _slab(rear_inset, length - front_inset, yh - 0.06, body_top, body_top + cabin_h, top0, top1, yh - 0.2,
                  faces=("-x", "+x", "-y", "+y"))
    roof = _slab(top0, top1, yh - 0.2, body_top + cabin_h, body_top + cabin_h + 0.03)
    tyres, rims = _wheels((length * 0.17, length * 0.83), radius, yh, 0.22)
    rear, front = _lamps(length, yh, body_top - 0.22)
    _add(b, meshes.concat(body, roof), x, length, heading, y_c, CAR_BODY, paint, speed, (y_c, yh, 0, 0))
    _add(b, glass, x, length, heading, y_c, GLASS, GLASS_COLOUR, speed)
    _add(b, tyres, x, length, heading, y_c, TYRE, TYRE_COLOUR, speed)
    _add(b, rims, x, length, heading, y_c, POLE, RIM_COLOUR, speed)
    _add(b, rear, x, length, heading, y_c, CAR_BODY, REAR_LAMP, speed)
    _add(b, front, x, length, heading, y_c, CAR_BODY, HEAD_LAMP, speed)


def _van(b: Builder, x, y_c, length, width, paint, speed, heading):
    d = b.detail
    yh = width / 2 + 0.05
    roof = d.uniform(1.9, 2.2)
    radius = d.uniform(0.32, 0.36)
    lower = _slab(0, length, yh, radius * 0.85, 1.0, 0.05, length - 0.15, yh - 0.03, 0.95)
    upper = _slab(0.05, length - 1.25, yh - 0.03, 1.0, roof)
    glass = _slab(length - 1.25, length - 0.2, yh - 0.05, 1.0, roof - 0.05, length - 1.25, length - 0.95, yh - 0.12,
                  faces=("+x", "-y", "+y"))
    cab_roof = _slab(length - 1.25, length - 0.95, yh - 0.12, roof - 0.05, roof)
    tyres, rims = _wheels((0.8, length - 0.75), radius, yh, 0.22)
    rear, front = _lamps(length, yh, 0.85)
    _add(b, meshes.concat(lower, upper, cab_roof), x, length, heading, y_c, CAR_BODY, paint, speed, (y_c, yh, 0, 0))
    _add(b, glass, x, length, heading, y_c, GLASS, GLASS_COLOUR, speed)
    _add(b, tyres, x, length, heading, y_c, TYRE, TYRE_COLOUR, speed)
    _add(b, rims, x, length, heading, y_c, POLE, RIM_COLOUR, speed)
    _add(b, rear, x, length, heading, y_c, CAR_BODY, REAR_LAMP, speed)
    _add(b, front, x, length, heading, y_c, CAR_BODY, HEAD_LAMP, speed)


def _truck(b: Builder, x, y_c, length, paint, speed, heading):
    d = b.detail
    yh = d.uniform(1.15, 1.25)
    radius = d.uniform(0.46, 0.5)
    cab_s = length - 2.3
    cab = _slab(cab_s, length, yh, radius * 0.9, 1.45)
    glass = _slab(cab_s + 0.3, length - 0.05, yh - 0.03, 1.45, 2.6, cab_s + 0.3, length - 0.3, yh - 0.1,
                  faces=("+x", "-y", "+y"))
    cab_roof = _slab(cab_s + 0.3, length - 0.3, yh - 0.1, 2.6, 2.7)
    cab_back = _slab(cab_s, cab_s + 0.3, yh, 1.45, 2.7)
    cargo = _slab(0, cab_s - 0.2, yh + 0.05, 0.95, d.uniform(3.0, 3.5))
    chassis = _slab(0.2, cab_s, yh - 0.35, radius * 0.8, 0.95)
    tyres, rims = _wheels((1.1, 2.4, length - 1.4), radius, yh, 0.3)
    box_colour = jitter(d, (0.85, 0.85, 0.83), 0.08) if d.random() < 0.6 else paint
    _add(b, meshes.concat(cab, cab_roof, cab_back), x, length, heading, y_c, CAR_BODY, paint, speed, (y_c, yh, 0, 0))
    _add(b, cargo, x, length, heading, y_c, CAR_BODY, box_colour, speed, (y_c, yh, 0, 0))
    _add(b, chassis, x, length, heading, y_c, POLE, (0.1, 0.1, 0.11), speed)
    _add(b, glass, x, length, heading, y_c, GLASS, GLASS_COLOUR, speed)
    _add(b, tyres, x, length, heading, y_c, TYRE, TYRE_COLOUR, speed)
    _add(b, rims, x, length, heading, y_c, POLE, RIM_COLOUR, speed)


def leaf_cluster(b: Builder, centre, radii, material, colour, param) -> None:
    """Foliage as a cluster of leaf blobs (icosahedra) over the ``radii`` ellipsoid's shell around a
    darker core, one primitive: light comes through the gaps between blobs, and the silhouette is ragged."""
    d = b.detail
    centre, radii = np.asarray(centre, dtype=np.float64), np.asarray(radii, dtype=np.float64)
    mean_r = float(np.mean(radii))
    # blob centres on the shell at ~0.7 of the radii and blobs ~0.3 of them: the cluster fills the
    # ellipsoid the analytic scene has, no more, so the two engines draw as much foliage
    blob_r = float(np.clip(0.3 * mean_r, 0.15, 1.0))
    shell = 4 * (SHELL * mean_r) ** 2  # the centres' shell area over pi
    n = int(np.clip(LEAF_COVER * shell / blob_r ** 2, 8, MAX_LEAF_BLOBS))
    direction = d.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    centres = centre + direction * radii * d.uniform(SHELL - 0.1, SHELL + 0.1, (n, 1))
    sizes = blob_r * d.uniform(0.75, 1.2, (n, 1)) * np.array([1.0, 1.0, 0.8])
    v, f = meshes._icosphere(LEAF_BLOB_SUBDIVISIONS)
    tris = (centres[:, None, :] + v[None] * sizes[:, None, :])[:, f].reshape(-1, 3, 3)
    nrm = np.broadcast_to((v / np.linalg.norm(v, axis=1, keepdims=True))[f], (n,) + f.shape + (3,)).reshape(-1, 3, 3)
    core = meshes.ellipsoid(centre, radii * (SHELL + 0.02), 0)
    b.mesh(*meshes.concat((tris.astype(np.float32), nrm.astype(np.float32)), core), material, colour, param)


def _limb(p0, p1, radius, segments=8):
    return meshes.cylinder(p0, p1, radius, segments)


def person(b: Builder, x, y, heading, speed=0.0) -> None:
    """A standing or walking person (legs, torso with arms, head: three primitives) at ``(x, y)``."""
    d = b.detail
    h = d.uniform(1.55, 1.92)
    stride = d.uniform(-0.15, 0.15) if speed else d.uniform(-0.04, 0.04)
    hip, shoulder = 0.5 * h, 0.81 * h
    legs = meshes.concat(_limb((stride, -0.09, 0.0), (0, -0.09, hip), 0.07), _limb((-stride, 0.09, 0.0), (0, 0.09, hip), 0.07))
    torso = _slab(-0.11, 0.11, 0.17, hip - 0.05, shoulder, -0.12, 0.12, 0.21)
    arms = meshes.concat(_limb((0, -0.24, shoulder - 0.03), (-stride * 0.8, -0.27, hip - 0.05), 0.045),
                         _limb((0, 0.24, shoulder - 0.03), (stride * 0.8, 0.27, hip - 0.05), 0.045))
    head = meshes.ellipsoid((0.01, 0, shoulder + 0.14), (0.1, 0.085, 0.12), 1)
    trousers, shirt = CLOTHES[d.integers(len(CLOTHES))], CLOTHES[d.integers(len(CLOTHES))]
    skin = jitter(d, SKIN[d.integers(len(SKIN))], 0.05)
    for soup, colour in ((legs, trousers), (meshes.concat(torso, arms), shirt), (head, skin)):
        _add(b, soup, x, 0.0, heading, y, PERSON, jitter(d, colour, 0.1), speed)


def cyclist(b: Builder, x, y, heading, speed) -> None:
    """A person riding a bicycle (two wheels, frame, rider: five primitives) from ``x`` along ``heading``."""
    d = b.detail
    r = 0.34
    rear, front, seat, crank, bar = (0, 0, r), (1.05, 0, r), (0.32, 0, 0.88), (0.47, 0, 0.33), (0.93, 0, 0.98)
    tyres = meshes.concat(*[meshes.cylinder((s, -0.02, r), (s, 0.02, r), r, 16) for s in (0.0, 1.05)])
    frame = meshes.concat(*[_limb(p, q, 0.02, 6) for p, q in ((rear, seat), (seat, crank), (crank, rear), (seat, bar),
                                                                 (crank, bar), (bar, front), ((0.88, -0.25, 1.0), (0.88, 0.25, 1.0)))])
    shoulder, knee_l, knee_r = (0.66, 0, 1.45), (0.62, -0.1, 0.62), (0.55, 0.1, 0.55)
    legs = meshes.concat(_limb((0.32, -0.1, 0.9), knee_l, 0.065), _limb(knee_l, (0.5, -0.12, 0.3), 0.055),
                         _limb((0.32, 0.1, 0.9), knee_r, 0.065), _limb(knee_r, (0.42, 0.12, 0.42), 0.055))
    torso = meshes.concat(_limb((0.34, 0, 0.95), shoulder, 0.15, 10),
                          _limb((0.66, -0.2, 1.42), (0.88, -0.24, 1.0), 0.04), _limb((0.66, 0.2, 1.42), (0.88, 0.24, 1.0), 0.04))
    head = meshes.ellipsoid((0.76, 0, 1.62), (0.11, 0.09, 0.12), 1)
    colour = CLOTHES[d.integers(len(CLOTHES))]
    parts = ((tyres, TYRE, TYRE_COLOUR), (frame, POLE, jitter(d, CLOTHES[d.integers(len(CLOTHES))], 0.1)),
             (legs, PERSON, CLOTHES[d.integers(len(CLOTHES))]), (torso, PERSON, colour),
             (head, PERSON, jitter(d, SKIN[d.integers(len(SKIN))], 0.05)))
    for soup, material, c in parts:
        _add(b, soup, x, 1.05, heading, y, material, c, speed)


def _sign_post(b: Builder, x, y) -> None:
    """A sign on a pole, facing the oncoming ego car (-X): round, square or triangular plate."""
    d = b.detail
    top = d.uniform(2.2, 2.7)
    b.mesh(*meshes.cylinder((x, y, 0.0), (x, y, top), 0.035, 10), POLE, jitter(d, (0.55, 0.56, 0.58), 0.05))
    size = d.uniform(0.28, 0.38)
    shape = d.integers(3)
    z = top - size
    if shape == 0:
        plate = meshes.cylinder((x - 0.05, y, z), (x - 0.03, y, z), size, 20)
    elif shape == 1:
        plate = meshes.box((x - 0.05, y - size, z - size), (x - 0.03, y + size, z + size))
    else:
        corners = np.array([(x - 0.05, y - size, z - size * 0.8), (x - 0.05, y + size, z - size * 0.8), (x - 0.05, y, z + size)])
        back = corners + (0.02, 0, 0)
        plate = meshes.concat(meshes._flat(corners[None, [0, 2, 1]]), meshes._flat(back[None]),
                              *[meshes._flat(np.array(q)) for q in _prism_sides(corners, back)])
    b.mesh(*plate, SIGN, SIGN_COLOURS[d.integers(len(SIGN_COLOURS))])


def _prism_sides(front, back):
    for i in range(3):
        j = (i + 1) % 3
        yield [(front[i], back[i], back[j]), (front[i], back[j], front[j])]


def near_drive(b: Builder, drive_m, road_half, verge_w, sidewalk_w, in_side_street, ego_speed, lane_m) -> None:
    """People on the sidewalks, cyclists at the lane edges, bollards and sign posts at the kerb, densest
    3-40 m ahead of the drive's frames (so every frame has some within 3-15 m of the camera)."""
    d = b.detail
    end = drive_m + 40.0
    for sign in (1.0, -1.0):
        x = d.uniform(3, 8)
        while x < end:
            if not in_side_street(x - 1, x + 1, sign):
                width = sidewalk_w if sidewalk_w > 0.8 else verge_w
                lateral = road_half + (verge_w if sidewalk_w > 0.8 else 0.0) + d.uniform(0.4, max(0.5, width - 0.4))
                walking = d.random() < 0.6
                heading = 1.0 if d.random() < 0.5 else -1.0
                person(b, x, sign * lateral, heading, heading * d.uniform(0.08, 0.15) if walking else 0.0)
            x += d.uniform(5, 16)
        x = d.uniform(3, 10)
        while x < end:
            if not in_side_street(x - 1, x + 1, sign):
                y = sign * (road_half + 0.3)
                if d.random() < 0.5:
                    b.mesh(*meshes.cylinder((x, y, 0.0), (x, y, d.uniform(0.8, 1.1)), 0.07, 10), POLE,
                           jitter(d, (0.3, 0.3, 0.32), 0.2))
                else:
                    _sign_post(b, x, y)
            x += d.uniform(6, 18)
    for _ in range(int(d.integers(1, 3))):
        if d.random() < 0.5:  # ahead in the ego lane, slower than the ego car
            cyclist(b, d.uniform(6, 25), -(lane_m - 0.45), 1.0, ego_speed * d.uniform(0.3, 0.6))
        else:
            cyclist(b, d.uniform(10, 60), lane_m - 0.45, -1.0, -d.uniform(0.3, 0.6))
