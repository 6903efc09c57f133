"""Zero-order TSK inference over the sliding variable s (Eq. (6) of the paper), no ROS import.

The N fuzzy sets over s are triangular inside and trapezoidal at the two shoulders: set r peaks
at its centre c_r and falls linearly to zero at the neighbouring centres; the first set is 1 for
every s <= c_1 and the last for every s >= c_N. Between two centres exactly two sets fire and
their strengths add up to 1, so the normalised strengths Psi_r = w_r / sum(w) equal the w_r and
Psi is a partition of unity for every s, however far outside the centres.

The output is p_hat(s) = P_hat^T Psi(s).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: the largest |centre| [rad/s]: s stays within a few rad/s of 0 on any loop that tracks
CENTRE_BOUND = 1.0e3


def validate_centres(centres: Sequence[float]) -> tuple[float, ...]:
    """Return the rule centres [rad/s] as a tuple; raise ValueError unless finite and increasing."""
    values = tuple(float(c) for c in centres)
    if len(values) < 2:
        raise ValueError(f"need at least 2 fuzzy rule centres, got {len(values)}")
    if not all(math.isfinite(c) and abs(c) <= CENTRE_BOUND for c in values):
        raise ValueError(f"fuzzy rule centres must be finite and within +-{CENTRE_BOUND} rad/s, "
                         f"got {list(values)}")
    if any(b <= a for a, b in zip(values, values[1:])):
        raise ValueError(f"fuzzy rule centres must be strictly increasing, got {list(values)}")
    return values


class FuzzyPartition:
    """Triangular / trapezoidal-shoulder partition of the s axis with the given centres."""

    def __init__(self, centres: Sequence[float]) -> None:
        self.centres = validate_centres(centres)
        self.size = len(self.centres)
        self._last_pair = self.size - 2
        self._centres_array = np.array(self.centres)
        self._widths_array = np.diff(self._centres_array)

    def bracket(self, s: float) -> tuple[int, float]:
        """Return (r, w): rules r and r + 1 fire with strengths 1 - w and w at s (0 <= w <= 1)."""
        c = self.centres
        r = bisect_right(c, s) - 1  # then clipped to 0 <= r <= N - 2, as min(max(r, 0), N - 2)
        if r < 0:
            r = 0
        elif r > self._last_pair:
            r = self._last_pair
        return r, clip_scalar((s - c[r]) / (c[r + 1] - c[r]), 0.0, 1.0)

    def memberships(self, s: float) -> list[float]:
        """Return Psi(s), the N normalised firing strengths at s [rad/s]; they sum to 1."""
        r, w = self.bracket(s)
        psi = [0.0] * self.size
        psi[r] = 1.0 - w
        psi[r + 1] = w
        return psi

    def bracket_batch(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`bracket` for an array of s: rule indices r and weights w of the same shape."""
        c = self._centres_array
        r = np.clip(np.searchsorted(c, s, side="right") - 1, 0, self.size - 2)
        w = np.clip((s - c[r]) / self._widths_array[r], 0.0, 1.0)
        return r, w

    def memberships_batch(self, s: np.ndarray) -> np.ndarray:
        """Return Psi for each s in an array of shape (M,), as an array of shape (M, N)."""
        r, w = self.bracket_batch(np.asarray(s, dtype=float))
        psi = np.zeros((r.shape[0], self.size))
        rows = np.arange(r.shape[0])
        psi[rows, r] = 1.0 - w
        psi[rows, r + 1] = w
        return psi


def tsk_output(left: Any, right: Any, w: Any) -> Any:
    """Return p_hat = P_hat^T Psi(s) of Eq. (6): between two centres only the sets r and r + 1
    fire, with Psi_r = 1 - w and Psi_r+1 = w, so p_hat = (1 - w) P_hat_r + w P_hat_r+1 [rad/s^2]
    (`left` = P_hat_r, `right` = P_hat_r+1; floats or numpy arrays)."""
    return (1.0 - w) * left + w * right


def adaptation_step(left: Any, right: Any, w: Any, increment: Any, bound: float,
                    clip: Callable[[Any, float, float], Any]) -> tuple[Any, Any]:
    """Return P_hat_r, P_hat_r+1 after one step of the adaptation law dP_hat/dt = gamma s Psi(s)
    (written after Eq. (6) in the paper): each moves by `increment` = gamma s dt [rad/s^2] times
    its Psi, then is projected onto [-bound, bound] by `clip` (min/max on floats, np.clip on
    arrays)."""
    return (clip(left + increment * (1.0 - w), -bound, bound),
            clip(right + increment * w, -bound, bound))


def clip_scalar(x: float, low: float, high: float) -> float:
    """min(max(x, low), high): the projection of the scalar path, written as the two
    comparisons the builtins make (the same result for every float, NaN and signed zeros
    included, without their generic argument handling: the law calls it several times a step)."""
    if low > x:  # max(x, low)
        x = low
    return high if high < x else x  # min(x, high)
