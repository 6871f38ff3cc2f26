"""KITTI framing: show the network another camera's image the way KITTI's camera frames a scene.

The networks learned from KITTI-framed images: 375 rows with the principal point (the horizon
of a level camera) on row ``KITTI_CY`` (172.9), so the rows above and below it say how far the
road is. After the resize to KITTI's focal length (:mod:`depthcli.intrinsics`), another camera's
image has other proportions: a 1936 x 1216 image at fx 1495 px becomes 934 x 587 with its
principal point on row ~293, and the network, reading distance from where a row lies in its
input, answers about twice too far (synthetic other-camera test: Abs Rel 0.55, median
predicted / true 1.23).

:class:`Framing` runs the network on a **window of KITTI's height** with the principal point on
KITTI's row (rows outside the image are edge-replicated), and on the rows from the window's top
to the image bottom for the rows below the window; rows above the window (above the top of
anything KITTI's camera sees, mostly sky and the upper parts of buildings and trees) repeat
the window's top row, as a vertical surface keeps its depth. On the same synthetic test: Abs Rel
0.29, median ratio 0.99 (docs/training.md § "Other cameras"). An image that is already
KITTI-framed (375 rows, principal point on KITTI's row) is run as it is.

numpy only: arrays in, arrays out; :class:`depthcli.inference.DepthPredictor` runs the crops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sensors import KITTI_CY, KITTI_HEIGHT


@dataclass(frozen=True)
class Framing:
    """Where KITTI's frame lies in a canonical-focal image of ``height`` rows.

    ``top``: the image row of the window's first row (negative: the window starts above the
    image); the window is rows ``[top, top + KITTI_HEIGHT)``.
    """

    height: int
    top: int

    @classmethod
    def of(cls, height: int, cy_px: float) -> "Framing":
        """The framing of an image of ``height`` rows whose principal point is on row ``cy_px``."""
        return cls(height, int(round(cy_px - KITTI_CY)))

    @classmethod
    def after_resize(cls, cy_px: float, height: int, resized_height: int) -> "Framing":
        """The framing of an image of ``height`` rows, principal point on row ``cy_px``, once
        resized to ``resized_height`` rows (pixel centres map as the resize maps them)."""
        return cls.of(resized_height, (cy_px + 0.5) * resized_height / height - 0.5)

    @property
    def bottom(self) -> int:
        return self.top + KITTI_HEIGHT

    @property
    def needed(self) -> bool:
        """False when the image is KITTI-framed already (one pass over it, as without framing)."""
        return not (self.top == 0 and self.bottom == self.height)

    def window(self, image: np.ndarray, fill: float | None = None) -> np.ndarray:
        """Rows ``[top, bottom)`` of ``image`` (``H x W [x C]``, ``H == height``): ``KITTI_HEIGHT`` rows.

        Rows outside the image repeat its edge rows (``fill`` None, for images) or hold ``fill``
        (e.g. 0 = no measurement, for depth targets).
        """
        first, last = max(self.top, 0), min(self.bottom, self.height)
        pad = [(first - self.top, self.bottom - last)] + [(0, 0)] * (image.ndim - 1)
        if fill is None:
            return np.pad(image[first:last], pad, mode="edge")
        return np.pad(image[first:last], pad, mode="constant", constant_values=fill)

    def crops(self, image: np.ndarray) -> list[np.ndarray]:
        """What the network sees: the :meth:`window` and, when the image goes on below it, rows
        ``[max(top, 0), height)``.

        Args:
            image: ``H x W x C`` (or ``H x W``) with ``H == height``.
        """
        first = max(self.top, 0)
        if self.bottom < self.height:
            return [self.window(image), np.ascontiguousarray(image[first:])]
        return [self.window(image)]

    def compose(self, depths: list[np.ndarray]) -> np.ndarray:
        """One ``height x W`` depth map from the crops' depths (same order as :meth:`crops`)."""
        first, last = max(self.top, 0), min(self.bottom, self.height)
        window = depths[0]
        out = np.empty((self.height, window.shape[1]), dtype=window.dtype)
        if len(depths) > 1:
            out[first:] = depths[1]
        out[first:last] = window[first - self.top:last - self.top]
        out[:first] = out[first]
        return out
