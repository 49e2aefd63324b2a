"""Least-squares value, rate and (optionally) parabola of one envelope quantity.

The line's sums are running sums, O(1) per sample, because this runs on the receive thread
for every envelope packet.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

__all__ = ["Trend"]

_MIN_FIT_SAMPLES = 3
_MIN_SPAN_FRACTION = 0.4  # no slope until the samples span this fraction of the window
_MIN_QUADRATIC_SAMPLES = 8
_REBASE_S = 5.0  # recompute the running sums from scratch this often
_QUADRATIC_SPAN_FRACTION = 0.8  # curvature only from a nearly full window


@dataclass(frozen=True)
class Trend:
    """Filtered value and slope of one quantity at time ``t_s`` (unit, unit per second).

    ``value`` and ``rate_per_s`` come from a least-squares line through the window;
    ``quadratic`` holds ``(c0, c1, c2)`` of a least-squares parabola
    ``x(t_s + tau) = c0 + c1 tau + c2 tau^2 / 2`` used for prediction (``None`` with too few
    samples), so a trend that is already turning back is not extrapolated as a straight line.
    """

    t_s: float
    value: float
    rate_per_s: float | None
    n_samples: int
    quadratic: tuple[float, float, float] | None = None

    def predict(self, tau_s: float) -> float:
        """Predicted value ``tau_s`` seconds ahead (parabola, else line, else constant)."""
        if self.quadratic is not None:
            c0, c1, c2 = self.quadratic
            return c0 + c1 * tau_s + 0.5 * c2 * tau_s * tau_s
        return self.value + (self.rate_per_s or 0.0) * tau_s

    def crossing_s(self, limit: float, *, rising: bool, horizon_s: float) -> float | None:
        """First time within ``horizon_s`` at which the prediction reaches ``limit`` (``None``: not)."""
        sign = 1.0 if rising else -1.0
        if sign * (self.predict(0.0) - limit) >= 0:
            return 0.0
        if self.quadratic is not None:
            c0, c1, c2 = (sign * c for c in self.quadratic)
            a, b, c = 0.5 * c2, c1, c0 - sign * limit  # a tau^2 + b tau + c = 0, c < 0
            roots = []
            if abs(a) < 1e-12:
                if b > 0:
                    roots.append(-c / b)
            else:
                disc = b * b - 4 * a * c
                if disc >= 0:
                    sq = math.sqrt(disc)
                    roots.extend(r for r in ((-b - sq) / (2 * a), (-b + sq) / (2 * a)) if r > 0)
            first = min(roots, default=None)
        elif self.rate_per_s is not None and sign * self.rate_per_s > 0:
            first = (limit - self.value) / self.rate_per_s
        else:
            first = None
        return first if first is not None and first <= horizon_s else None


class _History:
    """Samples of one quantity, with cached least-squares fits.

    A line through the last ``window_s`` gives value and rate. Its sums are kept as running
    sums (O(1) per sample, rebased every ``_REBASE_S`` to bound rounding), because this runs on
    the receive thread for every envelope packet. A parabola through the last
    ``curvature_window_s`` (longer: curvature is much noisier than slope) gives the prediction
    when enabled.
    """

    __slots__ = ("window_s", "curvature_window_s", "line", "samples", "trend",
                 "_t_ref", "_s1", "_s2", "_sx", "_s1x")

    def __init__(self, window_s: float, curvature_window_s: float) -> None:
        self.window_s = window_s
        # 0 turns the parabola off (linear prediction only)
        self.curvature_window_s = max(window_s, curvature_window_s) if curvature_window_s > 0 else 0.0
        self.line: deque[tuple[float, float]] = deque()
        self.samples: deque[tuple[float, float]] = deque()
        self.trend: Trend | None = None
        self._t_ref = 0.0
        self._s1 = self._s2 = self._sx = self._s1x = 0.0

    @property
    def last_t_s(self) -> float | None:
        return self.line[-1][0] if self.line else None

    @property
    def last_value(self) -> float | None:
        """The newest sample as measured (no fit)."""
        return self.line[-1][1] if self.line else None

    def _rebase(self, t_ref: float) -> None:
        self._t_ref = t_ref
        self._s1 = self._s2 = self._sx = self._s1x = 0.0
        for t, x in self.line:
            dt = t - t_ref
            self._s1 += dt
            self._s2 += dt * dt
            self._sx += x
            self._s1x += dt * x

    def add(self, t_s: float, value: float) -> Trend:
        line = self.line
        if not line or t_s - self._t_ref > _REBASE_S:
            line.append((t_s, value))
            while line[0][0] < t_s - self.window_s:
                line.popleft()
            self._rebase(line[0][0])
        else:
            line.append((t_s, value))
            dt = t_s - self._t_ref
            self._s1 += dt
            self._s2 += dt * dt
            self._sx += value
            self._s1x += dt * value
            oldest = t_s - self.window_s
            while line[0][0] < oldest:
                t, x = line.popleft()
                dt = t - self._t_ref
                self._s1 -= dt
                self._s2 -= dt * dt
                self._sx -= x
                self._s1x -= dt * x
        if self.curvature_window_s > 0:
            self.samples.append((t_s, value))
            oldest = t_s - self.curvature_window_s
            while self.samples[0][0] < oldest:
                self.samples.popleft()
        self.trend = self._fit(t_s)
        return self.trend

    def _fit(self, t_now: float) -> Trend:
        line = self.line
        n = len(line)
        sx = self._sx
        if n < _MIN_FIT_SAMPLES or t_now - line[0][0] < _MIN_SPAN_FRACTION * self.window_s:
            return Trend(t_now, sx / n, None, n)
        # shift the sums from t_ref to dt = 0 at the newest sample
        c = t_now - self._t_ref
        s1 = self._s1 - n * c
        s2 = self._s2 - 2.0 * c * self._s1 + n * c * c
        s1x = self._s1x - c * sx
        denom = n * s2 - s1 * s1
        if denom <= 1e-12:
            return Trend(t_now, sx / n, None, n)
        slope = (n * s1x - s1 * sx) / denom
        intercept = (sx - slope * s1) / n  # the line at dt = 0, i.e. at the newest sample
        quadratic = None
        if (self.curvature_window_s > 0 and len(self.samples) >= _MIN_QUADRATIC_SAMPLES
                and t_now - self.samples[0][0] >= _QUADRATIC_SPAN_FRACTION * self.curvature_window_s):
            quadratic = self._parabola(t_now)
        return Trend(t_now, intercept, slope, n, quadratic)

    def _parabola(self, t_now: float) -> tuple[float, float, float] | None:
        m = 0
        q1 = q2 = q3 = q4 = qx = q1x = q2x = 0.0
        for t, x in self.samples:
            dt = t - t_now
            dt2 = dt * dt
            m += 1
            q1 += dt
            q2 += dt2
            q3 += dt2 * dt
            q4 += dt2 * dt2
            qx += x
            q1x += dt * x
            q2x += dt2 * x
        return _solve_parabola(m, q1, q2, q3, q4, qx, q1x, q2x)


def _solve_parabola(n: float, s1: float, s2: float, s3: float, s4: float,
                    y0: float, y1: float, y2: float) -> tuple[float, float, float] | None:
    """Least-squares ``x = p0 + p1 dt + p2 dt^2`` (Cramer's rule); returns ``(p0, p1, 2 p2)``."""
    # normal equations [[n, s1, s2], [s1, s2, s3], [s2, s3, s4]] p = [y0, y1, y2]
    c00 = s2 * s4 - s3 * s3
    c01 = s1 * s4 - s3 * s2
    c02 = s1 * s3 - s2 * s2
    d = n * c00 - s1 * c01 + s2 * c02
    if abs(d) < 1e-18:
        return None
    p0 = (y0 * c00 - s1 * (y1 * s4 - s3 * y2) + s2 * (y1 * s3 - s2 * y2)) / d
    p1 = (n * (y1 * s4 - s3 * y2) - y0 * c01 + s2 * (s1 * y2 - y1 * s2)) / d
    p2 = (n * (s2 * y2 - y1 * s3) - s1 * (s1 * y2 - y1 * s2) + y0 * c02) / d
    return (p0, p1, 2.0 * p2)
