"""Planar regions shared by the risky navigation environments.

Both risky environments use a closed disc as their risky region (a point is inside iff its
squared distance to the centre is at most the squared radius) and draw their start positions
uniformly in a square, rejecting draws until one falls outside the disc.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def check_non_negative(**values: float) -> None:
    """Raises a clear error for the first value that is negative or not a number."""
    for name, value in values.items():
        if not float(value) >= 0.0:
            raise ValueError(
                f"{name} must be a non-negative number, got {value}; penalties are magnitudes "
                f"(subtracted from the reward) and radii are distances."
            )


def inside_disc(
    position: Sequence[float] | np.ndarray,
    centre: Sequence[float] | np.ndarray,
    radius: float,
) -> bool:
    """Whether a planar point lies in a closed disc.

    Args:
        position: the point ``(x, y)``.
        centre: the disc centre ``(x, y)``.
        radius: the disc radius (non-negative).

    Returns:
        ``True`` iff ``‖position − centre‖² ≤ radius²`` (the boundary counts as inside).

    Examples:
        >>> inside_disc((0.5, 0.79), (0.5, 0.5), 0.3)
        True
        >>> inside_disc((0.5, 0.81), (0.5, 0.5), 0.3)
        False
    """
    if not radius >= 0:
        raise ValueError(f"radius must be non-negative, got {radius}.")
    offset = np.asarray(position, dtype=np.float64)[:2] - np.asarray(centre, dtype=np.float64)
    return bool(np.dot(offset, offset) <= float(radius) ** 2)


def sample_outside_disc(
    rng: np.random.Generator,
    low: float,
    high: float,
    centre: Sequence[float] | np.ndarray,
    radius: float,
    *,
    max_tries: int = 10_000,
) -> np.ndarray:
    """Draws a point uniformly in the square ``[low, high]²``, rejected until outside a disc.

    Args:
        rng: the generator all draws come from (an environment's ``np_random``).
        low: lower bound of both coordinates.
        high: upper bound of both coordinates.
        centre: the disc centre.
        radius: the disc radius.

    Keyword Args:
        max_tries: number of draws after which the rejection loop gives up.

    Returns:
        A float64 array ``(x, y)`` outside the closed disc.

    Raises:
        RuntimeError: when ``max_tries`` draws all fell inside the disc (the square is
            probably covered by the disc: choose a larger square or a smaller disc).

    Examples:
        >>> point = sample_outside_disc(np.random.default_rng(0), 0.1, 0.9, (0.5, 0.5), 0.3)
        >>> bool(inside_disc(point, (0.5, 0.5), 0.3)), bool(((0.1 <= point) & (point <= 0.9)).all())
        (False, True)
    """
    if not low < high:
        raise ValueError(f"low must be smaller than high, got low={low}, high={high}.")
    for _ in range(int(max_tries)):
        point = rng.uniform(low, high, size=2)
        if not inside_disc(point, centre, radius):
            return point
    raise RuntimeError(
        f"No start position outside the disc (centre {tuple(centre)}, radius {radius}) was found "
        f"in {max_tries} uniform draws from [{low}, {high}]^2; use a larger square or a smaller disc."
    )
