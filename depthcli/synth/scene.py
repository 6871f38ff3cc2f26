"""Procedural street scenes: a seeded random layout of boxes, cylinders and ellipsoids (and, for the
mesh engine, triangle-mesh cars, leaf clusters and people: :mod:`.shapes`).

World metres: X forward along the road, Y left, Z up; the road is centred on ``Y = 0`` and the
ego car drives in the right-hand lane (``Y < 0``) towards +X, about one metre per frame.

A scene is built once per (seed, domain, scene index) and is static except for the cars that
drive, whose boxes (and mesh parts) move along X by ``speed_mpf`` metres per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import props, shapes
from .geometry import Builder, Geometry
from .materials import FACADE, FACADE_COLOURS, POLE, SIDEWALK, SIGN, SIGN_COLOURS, jitter

LANE_WIDTH_M = 3.4
SIDEWALK_HEIGHT_M = 0.15  #: kerb height
SEGMENT_M = 12.0  #: long objects (sidewalks) are split into segments this long for tight culling
NOISE_TILE = 256  #: side of the per-scene noise texture, texels
VIEW_AHEAD_M = 160.0  #: scene content is generated this far beyond the last ego position
VIEW_BEHIND_M = 30.0  #: and this far behind the first (the LiDAR's neighbours look back)

@dataclass
class Scene:
    """A street and the ego car's drive through it.

    Attributes:
        geometry: primitives at frame 0.
        box_speed_mpf: ``(B,)`` X velocity of each box, metres per frame (0 = static).
        part_speed_mpf: ``(M,)`` the same for each mesh part (none in analytic scenes).
        material: ``(P,)`` material code per primitive; colour ``(P, 3)`` linear RGB albedo in [0, 1];
            param ``(P, 4)`` material parameters (facade: window spacing m, floor height m, style, phase).
        road_half_width_m, sidewalk_width_m: street cross-section, metres.
        side_streets: ``(S, 2)`` X intervals where the road opens to the side, metres.
        lane_markings: 0 none, 1 centre dashes, 2 centre dashes + edge lines.
        ego_x0_m, ego_y_m, ego_speed_mpf: ego trajectory ``x = x0 + f * speed``.
        pitch_rad, roll_rad, yaw_rad: ``(F,)`` rig attitude per frame (small).
        noise: ``NOISE_TILE x NOISE_TILE`` float32 smooth noise in [0, 1], tiled over the scene.
    """

    geometry: Geometry
    box_speed_mpf: np.ndarray
    material: np.ndarray
    colour: np.ndarray
    param: np.ndarray
    road_half_width_m: float
    sidewalk_width_m: float
    side_streets: np.ndarray
    lane_markings: int
    ground_tint: np.ndarray
    ego_x0_m: float
    ego_y_m: float
    ego_speed_mpf: float
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    yaw_rad: np.ndarray
    noise: np.ndarray
    extras: dict = field(default_factory=dict)
    part_speed_mpf: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def speed_mpf(self) -> np.ndarray:
        """``(B + M,)`` X velocity of each box then each mesh part, metres per frame."""
        return np.concatenate([self.box_speed_mpf, self.part_speed_mpf])

    def geometry_at(self, frame: int) -> Geometry:
        """Primitives at ``frame`` (moving boxes and mesh parts shifted along X)."""
        g = self.geometry
        shift = np.zeros_like(g.box_lo)
        shift[:, 0] = self.box_speed_mpf * frame
        out = Geometry(g.box_lo + shift, g.box_hi + shift, g.cyl, g.ell_c, g.ell_r, g.mesh_tri, g.mesh_nrm, g.mesh_part,
                       g.n_mesh_parts)
        moving = self.part_speed_mpf != 0
        if moving.any() and frame != 0:
            tri_shift = (self.part_speed_mpf * frame).astype(np.float32)[g.mesh_part]
            out.mesh_tri = g.mesh_tri.copy()
            out.mesh_tri[:, :, 0] += tri_shift[:, None]
        return out

    def ego_position(self, frame: int) -> np.ndarray:
        """``(3,)`` ground point under the rig's origin at ``frame``, metres."""
        return np.array([self.ego_x0_m + frame * self.ego_speed_mpf, self.ego_y_m, 0.0])


def smooth_noise(rng: np.random.Generator, size: int = NOISE_TILE, octaves: int = 5) -> np.ndarray:
    """Tileable fractal value noise, ``size x size`` float32 in [0, 1] (bilinear-upsampled lattices)."""
    out = np.zeros((size, size), dtype=np.float64)
    amplitude, total = 1.0, 0.0
    for octave in range(octaves):
        cells = 4 * 2**octave
        lattice = rng.random((cells, cells))
        coords = np.arange(size) * cells / size
        i0 = np.floor(coords).astype(int)
        frac = coords - i0
        frac = frac * frac * (3 - 2 * frac)
        i1 = (i0 + 1) % cells
        rows = lattice[i0] * (1 - frac)[:, None] + lattice[i1] * frac[:, None]
        layer = rows[:, i0] * (1 - frac)[None, :] + rows[:, i1] * frac[None, :]
        out += amplitude * layer
        total += amplitude
        amplitude *= 0.55
    out /= total
    out = (out - out.min()) / (out.max() - out.min())
    return out.astype(np.float32)


@dataclass(frozen=True)
class _Street:
    """The layout numbers that every part of a street is placed by."""

    x_start: float
    x_end: float
    road_half: float
    sidewalk_w: float
    urban: float
    side: list  #: side streets: (x from, x to, which side: 0 left, 1 right, 2 both)
    residential: bool = False  #: detached houses set back behind front gardens, vegetation everywhere
    verge_w: float = 0.0  #: grass verge between the road and the sidewalk, metres (0 = none)

    @property
    def outer(self) -> float:
        """Distance from the road centre to the far edge of the sidewalk (or verge), metres."""
        return self.road_half + self.verge_w + self.sidewalk_w

    def in_side_street(self, x0: float, x1: float, side_sign: float) -> bool:
        for a, c, which in self.side:
            if which == 2 or (which == 0 and side_sign > 0) or (which == 1 and side_sign < 0):
                if x0 < c and x1 > a:
                    return True
        return False


def make_scene(rng: np.random.Generator, n_frames: int, urban: float | None = None,
               residential: bool | None = None, mesh: bool = False) -> Scene:
    """Build a random street for a drive of ``n_frames`` frames.

    Args:
        rng: the scene's own generator (derive it from the seed; the layout depends only on it).
        n_frames: frames in the drive (the street is made long enough to look ahead of the last one).
        urban: 0 (leafy suburb) .. 1 (dense city block); random when None.
        residential: about half the scenes (random when None) are residential drives like
            KITTI's: detached houses 3-10 m back with gaps, front gardens behind hedges, fences or
            low walls, bushes and grass verges, tree masses whose canopies come down low.
        mesh: the scene for the mesh engine: the same street (every analytic number is drawn from
            ``rng`` as without it), with cars, vans and trucks of body, glass and wheels, trees and
            bushes of leaf clusters, and people, cyclists, poles and signs near the drive, whose
            details come from a second stream of ``rng`` (:mod:`.shapes`).
    """
    residential = bool(rng.random() < 0.5) if residential is None else residential
    if urban is None:
        urban = float(rng.uniform(0.0, 0.3)) if residential else float(rng.uniform(0.2, 1.0))
    speed = float(rng.uniform(0.85, 1.15))
    drive_m = n_frames * speed
    x_start, x_end = -VIEW_BEHIND_M, drive_m + VIEW_AHEAD_M
    n_lanes_half = 1
    parking = rng.random() < 0.8
    road_half = n_lanes_half * LANE_WIDTH_M + (2.2 if parking else 0.4) + rng.uniform(-0.3, 0.6)
    sidewalk_w = float(rng.uniform(1.8, 3.6))
    verge_w = 0.0
    if residential:
        verge_w = float(rng.uniform(0.8, 3.0)) if rng.random() < 0.65 else 0.0
        if rng.random() < 0.2:  # no sidewalk on this street, only grass
            sidewalk_w, verge_w = 0.0, float(rng.uniform(1.5, 4.0))
        else:
            sidewalk_w = float(rng.uniform(1.5, 2.6))
    # the mesh shapes' details come from rng's bit generator jumped 2**127 steps ahead: reproducible from
    # the seed, and drawing from it leaves rng's own draws (the street) as they are without mesh
    b = Builder(np.random.Generator(rng.bit_generator.jumped()) if mesh else None)

    # side streets: X intervals where both kerbs and buildings open up
    side = []
    x = x_start + rng.uniform(40, 120)
    while x < x_end:
        width = rng.uniform(9, 14)
        side.append((x, x + width, rng.integers(0, 3)))  # which side: 0 left, 1 right, 2 both
        x += width + rng.uniform(60, 140)
    side_streets = np.array([(a, c) for a, c, _ in side], dtype=np.float64).reshape(-1, 2)
    street = _Street(x_start, x_end, road_half, sidewalk_w, urban, side, residential, verge_w)

    for sign in (1.0, -1.0):
        _sidewalks(b, rng, street, sign)
        if residential:
            _houses(b, rng, street, sign)
            _verge_plants(b, rng, street, sign)
        else:
            _buildings(b, rng, street, sign)
        _back_row(b, rng, street, sign)
        _street_furniture(b, rng, street, sign)
    _traffic(b, rng, street, parking, speed)
    if mesh:
        shapes.near_drive(b, drive_m, street.road_half, street.verge_w, street.sidewalk_w, street.in_side_street,
                          speed, LANE_WIDTH_M)

    geometry, speeds, material, colour, param = b.build()
    box_speed = speeds[:len(geometry.box_lo)]
    base_pitch, base_roll = rng.normal(0, np.deg2rad(0.4)), rng.normal(0, np.deg2rad(0.3))
    frames = np.arange(n_frames)
    phase = rng.uniform(0, 2 * np.pi, 3)
    pitch = base_pitch + np.deg2rad(0.15) * np.sin(0.7 * frames + phase[0])
    roll = base_roll + np.deg2rad(0.1) * np.sin(0.5 * frames + phase[1])
    yaw = np.deg2rad(0.3) * np.sin(0.2 * frames + phase[2])
    return Scene(
        geometry=geometry, box_speed_mpf=box_speed, material=material, colour=colour, param=param,
        road_half_width_m=float(road_half), sidewalk_width_m=sidewalk_w, side_streets=side_streets,
        lane_markings=int(rng.integers(0, 3)), ground_tint=jitter(rng, (1.0, 1.0, 1.0), 0.06).astype(np.float32),
        ego_x0_m=0.0, ego_y_m=-LANE_WIDTH_M / 2 + float(rng.uniform(-0.2, 0.2)), ego_speed_mpf=speed,
        pitch_rad=pitch, roll_rad=roll, yaw_rad=yaw, noise=smooth_noise(rng),
        extras={"residential": residential, "verge_m": verge_w}, part_speed_mpf=speeds[len(geometry.box_lo):],
    )


def _sidewalks(b: Builder, rng, street: _Street, sign: float) -> None:
    """Sidewalk segments on side ``sign`` (raised by the kerb height), broken at side streets;
    behind a grass verge when the street has one, the road edged by a kerb stone."""
    kerb = street.road_half + street.verge_w
    outer = kerb + street.sidewalk_w
    x = street.x_start
    while x < street.x_end:
        x1 = min(x + SEGMENT_M, street.x_end)
        if not street.in_side_street(x, x1, sign):
            if street.sidewalk_w > 0:
                y0, y1 = sorted((sign * kerb, sign * outer))
                b.box((x, y0, 0.0), (x1, y1, SIDEWALK_HEIGHT_M), SIDEWALK, jitter(rng, (0.55, 0.54, 0.52), 0.05))
            if street.verge_w > 0:  # kerb stones between the road and the grass
                y0, y1 = sorted((sign * street.road_half, sign * (street.road_half + 0.15)))
                b.box((x, y0, 0.0), (x1, y1, 0.12), SIDEWALK, jitter(rng, (0.62, 0.61, 0.58), 0.05))
        x = x1


def _buildings(b: Builder, rng, street: _Street, sign: float) -> None:
    """The front row of buildings with random setbacks and gaps; front gardens, hedges, trees."""
    urban, outer = street.urban, street.outer
    setback_mean = rng.uniform(0.0, 5.0) * (1.2 - urban)
    x = street.x_start + rng.uniform(-5, 5)
    while x < street.x_end:
        width = rng.uniform(8, 26)
        gap = rng.uniform(0, 2) if rng.random() < urban else rng.uniform(2, 12)
        x1 = x + width
        if street.in_side_street(x - 2, x1 + 2, sign):
            x = x1 + gap
            continue
        setback = max(0.0, setback_mean + rng.normal(0, 1.5))
        depth = rng.uniform(10, 18)
        height = rng.uniform(6, 12) + urban * rng.uniform(0, 16)
        y_front = sign * (outer + setback)
        y_back = sign * (outer + setback + depth)
        y0, y1 = sorted((y_front, y_back))
        colour = jitter(rng, FACADE_COLOURS[rng.integers(len(FACADE_COLOURS))])
        window_spacing = rng.uniform(1.8, 3.5)
        floor_h = rng.uniform(2.8, 3.6)
        style = float(rng.integers(0, 3))
        b.box((x, y0, 0.0), (x1, y1, height), FACADE, colour, (window_spacing, floor_h, style, rng.uniform(0, 10)))
        if setback > 1.5 and rng.random() < 0.6:  # front garden with a hedge or a low wall
            hedge_h = rng.uniform(0.7, 1.6)
            yh0, yh1 = sorted((sign * (outer + 0.2), sign * (outer + 0.2 + rng.uniform(0.5, 1.0))))
            if rng.random() < 0.7:
                props.hedge(b, rng, x, x1, yh0, yh1, hedge_h)
            else:
                props.wall(b, rng, x, x1, yh0, yh1, min(hedge_h, 1.0))
        if setback > 3 and rng.random() < 0.5:
            props.tree(b, rng, (x + x1) / 2 + rng.uniform(-3, 3), sign * (outer + setback * 0.5))
        x = x1 + gap


def _back_row(b: Builder, rng, street: _Street, sign: float) -> None:
    """A second row of buildings, visible through gaps and side streets (in residential streets a
    sparse one, with tree masses between, so sky and far background show through the gaps)."""
    outer = street.outer
    x = street.x_start
    while x < street.x_end + 60:
        width = rng.uniform(15, 40)
        if street.residential:
            if rng.random() < 0.75:
                props.tree_mass(b, rng, x + width / 2, sign * (outer + rng.uniform(18, 40)), big=True)
            x += width + rng.uniform(5, 30)
            continue
        y_front = sign * (outer + rng.uniform(25, 45))
        y0, y1 = sorted((y_front, y_front + sign * 15))
        height = rng.uniform(8, 20) + street.urban * rng.uniform(0, 15)
        colour = jitter(rng, FACADE_COLOURS[rng.integers(len(FACADE_COLOURS))])
        b.box((x, y0, 0.0), (x + width, y1, height), FACADE, colour,
              (rng.uniform(1.8, 3.5), rng.uniform(2.8, 3.6), float(rng.integers(0, 3)), rng.uniform(0, 10)))
        x += width + rng.uniform(0, 6)


def _street_furniture(b: Builder, rng, street: _Street, sign: float) -> None:
    """Poles (with lamp heads), signs and trees on the sidewalk."""
    kerb = street.road_half
    x = street.x_start + rng.uniform(0, 10)
    while x < street.x_end:
        y = sign * (kerb + 0.45)
        if not street.in_side_street(x - 1, x + 1, sign):
            kind = rng.random()
            if kind < 0.35:
                height = rng.uniform(5, 8)
                b.cylinder(x, y, rng.uniform(0.07, 0.12), 0.0, height, POLE, jitter(rng, (0.45, 0.46, 0.48)))
                if rng.random() < 0.7:  # lamp head reaching over the road
                    b.box((x - 0.15, min(y, y - sign * 1.2), height - 0.2), (x + 0.15, max(y, y - sign * 1.2), height),
                          POLE, (0.35, 0.35, 0.37))
            elif kind < 0.6:
                b.cylinder(x, y, 0.04, 0.0, 2.6, POLE, (0.55, 0.56, 0.58))
                size = rng.uniform(0.5, 0.8)
                b.box((x - 0.03, y - size / 2, 2.0), (x + 0.03, y + size / 2, 2.0 + size), SIGN,
                      SIGN_COLOURS[rng.integers(len(SIGN_COLOURS))])
            elif kind < 0.6 + 0.4 * (1.2 - street.urban) and street.sidewalk_w > 1.5:
                props.tree(b, rng, x, sign * (kerb + street.verge_w + rng.uniform(0.6, street.sidewalk_w - 0.6)))
        x += rng.uniform(8, 25)


def _traffic(b: Builder, rng, street: _Street, parking: bool, speed: float) -> None:
    """Cars parked along both kerbs, oncoming traffic, and traffic ahead in the ego lane."""
    if parking:
        for sign in (1.0, -1.0):
            x = street.x_start + rng.uniform(0, 6)
            density = rng.uniform(0.35, 0.85)
            while x < street.x_end:
                length = rng.uniform(3.8, 4.9)
                if rng.random() < density and not street.in_side_street(x - 1, x + length + 1, sign):
                    y_c = sign * (street.road_half - rng.uniform(1.0, 1.25))
                    props.car(b, rng, x, y_c, length, 0.0)
                x += length + rng.uniform(0.8, 3.0)
    n_oncoming = rng.integers(1, 5)
    for _ in range(n_oncoming):
        x0 = rng.uniform(10, street.x_end)
        props.car(b, rng, x0, LANE_WIDTH_M / 2 + rng.uniform(-0.3, 0.3), rng.uniform(3.8, 4.9), -rng.uniform(0.8, 1.8))
    if rng.random() < 0.5:
        # never slower than the ego car, so it cannot be caught up with on a long drive
        props.car(b, rng, rng.uniform(12, 30), -LANE_WIDTH_M / 2, rng.uniform(3.8, 4.9), speed * rng.uniform(1.0, 1.1))


def _houses(b: Builder, rng, street: _Street, sign: float) -> None:
    """Residential side: detached houses 3-10 m back with gaps between them (the far background
    and the sky show through), front gardens with lawns, bushes and trees, and at the property
    line a hedge (some 1-2.5 m tall), a fence, a low wall or nothing."""
    outer = street.outer
    x = street.x_start + rng.uniform(-5, 5)
    while x < street.x_end:
        plot = rng.uniform(14, 28)
        x1 = x + plot
        if street.in_side_street(x - 2, x1 + 2, sign):
            x = x1
            continue
        setback = rng.uniform(3, 10)
        width = rng.uniform(7, min(14, plot - 3))
        hx0 = x + rng.uniform(1, plot - width - 1)
        depth = rng.uniform(8, 12)
        height = rng.uniform(2.8, 3.2) * int(rng.integers(1, 3)) + rng.uniform(0.3, 0.8)
        y0, y1 = sorted((sign * (outer + setback), sign * (outer + setback + depth)))
        colour = jitter(rng, FACADE_COLOURS[rng.integers(len(FACADE_COLOURS))])
        style = float(2 if rng.random() < 0.35 else 0)
        b.box((hx0, y0, 0.0), (hx0 + width, y1, height), FACADE, colour,
              (rng.uniform(2.2, 3.5), rng.uniform(2.7, 3.1), style, rng.uniform(0, 10)))
        # a stepped roof: two narrowing slabs along the ridge, dark tiles
        roof = jitter(rng, (0.30, 0.14, 0.10) if rng.random() < 0.6 else (0.16, 0.16, 0.17), 0.15)
        ym, half = (y0 + y1) / 2, (y1 - y0) / 2
        for step, frac in ((0.0, 0.85), (1.0, 0.5)):
            b.box((hx0 - 0.3, ym - half * frac, height + step), (hx0 + width + 0.3, ym + half * frac, height + step + 1.0),
                  FACADE, roof, (3.0, 3.0, 3.0, 0.0))  # style 3: roof, no windows
        # the property line
        line = rng.random()
        yl0, yl1 = sorted((sign * (outer + 0.3), sign * (outer + 0.3 + rng.uniform(0.6, 1.2))))
        drive0 = hx0 + width + 0.5 if rng.random() < 0.6 else None  # a gap for the driveway
        segments = [(x, drive0), (drive0 + 3.0, x1)] if drive0 is not None and drive0 + 3.0 < x1 else [(x, x1)]
        for a, c in segments:
            if c - a < 0.5:
                continue
            if line < 0.45:
                props.hedge(b, rng, a, c, yl0, yl1, rng.uniform(1.0, 2.5) if rng.random() < 0.5 else rng.uniform(0.6, 1.2))
            elif line < 0.65:
                yf0, yf1 = sorted((sign * (outer + 0.3), sign * (outer + 0.36)))
                props.fence(b, rng, a, c, yf0, yf1, rng.uniform(0.8, 1.8))
            elif line < 0.8:
                props.wall(b, rng, a, c, yl0, yl0 + 0.3, rng.uniform(0.4, 0.9))
        # the garden
        for _ in range(int(rng.integers(0, 4))):
            props.bush(b, rng, rng.uniform(x, x1), sign * (outer + rng.uniform(1.5, max(2.0, setback - 0.5))),
                  rng.uniform(0.8, 2.2))
        if rng.random() < 0.45:
            props.tree_mass(b, rng, rng.uniform(x, x1), sign * (outer + setback + rng.uniform(-1, depth + 4)))
        elif rng.random() < 0.4:
            props.tree(b, rng, rng.uniform(x, x1), sign * (outer + rng.uniform(2, setback)))
        x = x1


def _verge_plants(b: Builder, rng, street: _Street, sign: float) -> None:
    """Bushes on the grass verge and hedges right at the road side where there is no sidewalk."""
    if street.verge_w < 0.6:
        return
    inner = street.road_half + 0.4
    x = street.x_start + rng.uniform(0, 15)
    while x < street.x_end:
        length = rng.uniform(1, 12)
        if not street.in_side_street(x - 1, x + length + 1, sign):
            kind = rng.random()
            if kind < 0.45:
                props.bush(b, rng, x + length / 2, sign * (inner + street.verge_w / 2), min(street.verge_w + 0.4, rng.uniform(0.8, 2.0)))
                length = 2.0
            elif kind < 0.7 and street.sidewalk_w == 0:
                y0, y1 = sorted((sign * (inner + 0.2), sign * (inner + 0.2 + min(1.2, street.verge_w - 0.3))))
                props.hedge(b, rng, x, x + length, y0, y1, rng.uniform(1.0, 2.5))
        x += length + rng.uniform(3, 20)
