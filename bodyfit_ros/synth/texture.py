"""Procedural textures: seeded 3-D value noise and the materials of the scene.

Clothing is textured in body-part coordinates (metres in the part's own frame), so the
pattern moves with the body; skin has a much weaker texture; the wall and the floor have
their own patterns. Albedos are linear RGB in [0, 1].
"""

import numpy as np

#: Material identifiers of the body parts.
SHIRT, TROUSERS, SKIN, HEAD, SHOES = range(5)


class ValueNoise3D:
    """Smooth, periodic 3-D value noise on an integer lattice.

    Parameters
    ----------
    seed : int
    size : int
        Lattice period in cells (the noise repeats every ``size`` units).
    """

    def __init__(self, seed: int, size: int = 32):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
        self.size = int(size)
        self.lattice = rng.uniform(-1.0, 1.0, (self.size,) * 3)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Noise in [-1, 1] at ``points``.

        Parameters
        ----------
        points : ndarray, shape (N, 3)
            Lattice coordinates (multiply metres by a frequency in cycles per metre).

        Returns
        -------
        ndarray, shape (N,)
        """
        p = np.asarray(points, dtype=float)
        base = np.floor(p)
        f = p - base
        w = f * f * (3.0 - 2.0 * f)
        i = base.astype(np.int64) % self.size
        j = (i + 1) % self.size
        lat = self.lattice
        out = np.zeros(len(p))
        for dx in (0, 1):
            ix = j[:, 0] if dx else i[:, 0]
            wx = w[:, 0] if dx else 1.0 - w[:, 0]
            for dy in (0, 1):
                iy = j[:, 1] if dy else i[:, 1]
                wy = w[:, 1] if dy else 1.0 - w[:, 1]
                for dz in (0, 1):
                    iz = j[:, 2] if dz else i[:, 2]
                    wz = w[:, 2] if dz else 1.0 - w[:, 2]
                    out += wx * wy * wz * lat[ix, iy, iz]
        return out

    def fbm(self, points: np.ndarray, octaves: int = 2) -> np.ndarray:
        """Fractal sum of ``octaves`` octaves (each twice the frequency, half the weight)."""
        p = np.asarray(points, dtype=float)
        out = np.zeros(len(p))
        weight, total = 1.0, 0.0
        for k in range(octaves):
            out += weight * self(p * (2.0 ** k) + 17.0 * k)
            total += weight
            weight *= 0.5
        return out / total


_BASE = {
    SHIRT: np.array([0.72, 0.20, 0.16]),
    TROUSERS: np.array([0.16, 0.22, 0.42]),
    SKIN: np.array([0.80, 0.58, 0.45]),
    SHOES: np.array([0.10, 0.09, 0.09]),
}
_HAIR = np.array([0.20, 0.13, 0.08])
_STRIPE = np.array([0.92, 0.86, 0.62])


#: Colours of the clutter wall's objects, linear RGB (the default clothes' colours among
#: them, so a person stands in front of their own colours somewhere).
_CLUTTER = np.array([
    [0.72, 0.20, 0.16], [0.16, 0.22, 0.42], [0.62, 0.64, 0.58], [0.85, 0.75, 0.35],
    [0.25, 0.45, 0.30], [0.55, 0.35, 0.55], [0.12, 0.11, 0.10], [0.80, 0.58, 0.45],
    [0.40, 0.30, 0.22], [0.90, 0.90, 0.88], [0.30, 0.55, 0.70], [0.65, 0.45, 0.20],
])


def clutter_albedo(a: np.ndarray, b: np.ndarray, noise: ValueNoise3D,
                   cell_m: float = 0.22) -> np.ndarray:
    """A cluttered pattern of many coloured objects on a 2-D surface, shape (N, 3).

    Staggered cells (``cell_m`` wide, 0.8 of that high) of colours drawn from
    :data:`_CLUTTER` by the noise, each with its own fine grain and dark edges
    (shelves and box outlines).

    Parameters
    ----------
    a, b : ndarray, shape (N,)
        Surface coordinates, metres (horizontal, vertical).
    noise : ValueNoise3D
    cell_m : float
        Cell width, metres.
    """
    height = 0.8 * cell_m
    row = np.floor(b / height)
    shifted = a / cell_m + 0.5 * (row % 2)
    col = np.floor(shifted)
    pick = noise(np.stack([col * 0.731 + 3.1, row * 0.917 + 7.3, np.full_like(a, 2.5)],
                          axis=1))
    index = np.clip(((pick + 1.0) * 0.5 * len(_CLUTTER) * 1.6).astype(np.int64)
                    % len(_CLUTTER), 0, len(_CLUTTER) - 1)
    p = np.stack([a, b, np.full_like(a, 5.9)], axis=1)
    grain = noise(p * 35.0 + 200.0)
    colour = _CLUTTER[index] * (1.0 + 0.25 * grain[:, None])
    edge = (np.abs(shifted - np.round(shifted)) * cell_m < 0.01) | (
        np.abs(b / height - np.round(b / height)) * height < 0.012)
    colour[edge] *= 0.35
    return np.clip(colour, 0.0, 1.0)


def body_albedo(material: int, q: np.ndarray, offset: np.ndarray,
                noise: ValueNoise3D, clothing: str = 'default') -> np.ndarray:
    """Albedo of body-surface points.

    Parameters
    ----------
    material : int
        One of :data:`SHIRT`, :data:`TROUSERS`, :data:`SKIN`, :data:`HEAD`, :data:`SHOES`.
    q : ndarray, shape (N, 3)
        The points in the part's own frame (X left, Y along the part/up, Z forward),
        metres.
    offset : ndarray, shape (3,)
        Per-part offset into the noise, so parts do not repeat each other.
    noise : ValueNoise3D
    clothing : {'default', 'like_wall'}
        ``'like_wall'``: shirt and trousers printed with the clutter wall's pattern
        (:func:`clutter_albedo`, smaller cells).

    Returns
    -------
    ndarray, shape (N, 3)
        Linear RGB in [0, 1].
    """
    if clothing == 'like_wall' and material in (SHIRT, TROUSERS):
        around = np.arctan2(q[:, 0], q[:, 2]) * 0.12 + offset[0]
        return clutter_albedo(around, q[:, 1] + offset[1], noise, cell_m=0.09)
    n1 = noise(q * 30.0 + offset)
    n2 = noise(q * 75.0 + offset + 5.0)
    if material == SHIRT:
        stripe = 0.5 + 0.5 * np.sin(2 * np.pi * q[:, 1] / 0.085 + 1.5 * n1)
        stripe = np.clip((stripe - 0.35) * 3.0, 0.0, 1.0)[:, None]
        colour = (1 - stripe) * _BASE[SHIRT] + stripe * _STRIPE
        colour = colour * (1.0 + 0.22 * n1[:, None] + 0.12 * n2[:, None])
    elif material == TROUSERS:
        colour = _BASE[TROUSERS] * (1.0 + 0.30 * n1[:, None] + 0.22 * n2[:, None])
    elif material == SHOES:
        colour = _BASE[SHOES] * (1.0 + 0.25 * n2[:, None])
    else:
        colour = _BASE[SKIN] * (1.0 + 0.05 * n1[:, None] + 0.03 * n2[:, None])
        if material == HEAD:
            # Hair on the crown and the back of the head (head frame: Y up, Z forward).
            hair = (q[:, 1] > 0.03 + 0.02 * n1) | ((q[:, 2] < -0.02) & (q[:, 1] > -0.05))
            hair_colour = _HAIR * (1.0 + 0.25 * n2[:, None])
            colour = np.where(hair[:, None], hair_colour, colour)
    return np.clip(colour, 0.0, 1.0)


def wall_albedo(x: np.ndarray, y: np.ndarray, noise: ValueNoise3D,
                style: str = 'posters') -> np.ndarray:
    """Albedo of the back wall at camera-frame ``x``, ``y`` (metres), shape (N, 3).

    ``style`` ``'posters'``: a plain wall with three posters; ``'clutter'``:
    :func:`clutter_albedo`.
    """
    if style == 'clutter':
        return clutter_albedo(x, y, noise)
    p = np.stack([x, y, np.full_like(x, 3.7)], axis=1)
    low = noise(p * 1.2 + 40.0)
    mid = noise(p * 9.0 + 60.0)
    high = noise(p * 28.0 + 80.0)
    base = np.array([0.62, 0.64, 0.58]) + np.outer(low, [0.10, 0.03, -0.06])
    colour = base * (1.0 + 0.22 * mid[:, None] + 0.14 * high[:, None])
    # A few posters: rectangles of their own colour and pattern.
    posters = ((-1.9, -1.1, -0.6, 0.2, (0.25, 0.45, 0.30)),
               (1.0, -0.9, 1.8, -0.1, (0.55, 0.35, 0.55)),
               (-0.6, -1.5, 0.5, -1.05, (0.85, 0.75, 0.35)))
    for x0, y0, x1, y1, tint in posters:
        inside = (x > x0) & (x < x1) & (y > y0) & (y < y1)
        if np.any(inside):
            pattern = 0.5 + 0.5 * np.sin(x[inside] * 40.0 + 6.0 * mid[inside])
            colour[inside] = np.outer(0.6 + 0.5 * pattern, tint)
    return np.clip(colour, 0.0, 1.0)


def floor_albedo(x: np.ndarray, z: np.ndarray, noise: ValueNoise3D) -> np.ndarray:
    """Albedo of the floor at camera-frame ``x``, ``z`` (metres), shape (N, 3)."""
    tile = (np.floor(x / 0.45) + np.floor(z / 0.45)).astype(np.int64) % 2
    p = np.stack([x, np.full_like(x, 11.3), z], axis=1)
    grain = noise(p * np.array([40.0, 1.0, 8.0]) + 100.0)
    fine = noise(p * 30.0 + 130.0)
    a = np.array([0.55, 0.42, 0.30])
    b = np.array([0.42, 0.30, 0.20])
    colour = np.where(tile[:, None] == 0, a, b)
    colour = colour * (1.0 + 0.20 * grain[:, None] + 0.12 * fine[:, None])
    # Grout lines between the tiles.
    gx = np.abs(x / 0.45 - np.round(x / 0.45)) * 0.45
    gz = np.abs(z / 0.45 - np.round(z / 0.45)) * 0.45
    grout = (gx < 0.008) | (gz < 0.008)
    colour[grout] = np.array([0.75, 0.73, 0.70])
    return np.clip(colour, 0.0, 1.0)
