"""Materials of the synthetic scenes: one code per primitive, their names and base colours.

The code selects a primitive's procedural texture (:mod:`.texture`) and its LiDAR reflectance
(:mod:`.pipeline`); the ground is textured by its position instead.
"""

from __future__ import annotations

import numpy as np

FACADE, SIDEWALK, CAR_BODY, CAR_CABIN, POLE, SIGN, TRUNK, FOLIAGE, HEDGE, WALL, FENCE = range(11)
GLASS, TYRE, PERSON = range(11, 14)  #: the mesh engine's shapes only (:mod:`.shapes`)
MATERIAL_NAMES = ("facade", "sidewalk", "car_body", "car_cabin", "pole", "sign", "trunk", "foliage", "hedge", "wall",
                  "fence", "glass", "tyre", "person")

CAR_PAINTS = np.array([[0.85, 0.85, 0.85], [0.60, 0.62, 0.65], [0.08, 0.08, 0.09], [0.55, 0.08, 0.07],
                       [0.10, 0.18, 0.45], [0.25, 0.30, 0.28], [0.75, 0.70, 0.55], [0.35, 0.05, 0.10]])
FACADE_COLOURS = np.array([[0.80, 0.74, 0.62], [0.88, 0.86, 0.80], [0.58, 0.30, 0.22], [0.62, 0.60, 0.58],
                           [0.75, 0.62, 0.45], [0.50, 0.52, 0.55], [0.85, 0.80, 0.70], [0.45, 0.25, 0.20]])
SIGN_COLOURS = np.array([[0.10, 0.25, 0.70], [0.80, 0.10, 0.10], [0.92, 0.92, 0.92], [0.95, 0.75, 0.10]])


def jitter(rng: np.random.Generator, colour, amount: float = 0.08) -> np.ndarray:
    """``colour`` (RGB in [0, 1]) with each channel scaled by a random factor within +-``amount``."""
    return np.clip(np.asarray(colour) * (1 + rng.uniform(-amount, amount, 3)), 0, 1)
