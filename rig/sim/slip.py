"""Wheel slip: what each wheel really moves the robot, against what its odometry
counts. A real robot's wheels slip on cloth and felt by a few per cent, more when
turning, and not the same on both sides, so dead reckoning drifts in heading and
then in position without bound.

Model: per wheel, ground travel = counted travel × (1 + amount · n(t)), n a
unit-variance Gauss-Markov process (AR(1) on a fixed time grid, correlation time
`TAU_S`), the two wheels independent. It draws from its own random stream
(seeded from the session seed and a fixed stream number), on a grid of rig time,
so the rest of the twin world draws exactly what it drew before, and the slip
does not depend on how often the world is stepped.
"""

from __future__ import annotations

import math

import numpy as np

BLOCK_S = 0.05  # the slip changes at this interval of rig time
TAU_S = 1.5  # correlation time of the slip process
STREAM = 13  # this process's random stream (numpy SeedSequence entropy (seed, STREAM))
MAX_SLIP = 0.9  # a wheel never moves the robot backwards or by twice its travel


class WheelSlip:
    def __init__(self, amount: float, seed: int) -> None:
        if amount < 0:
            raise ValueError("wheel slip amount must be >= 0")
        self.amount = amount
        self.rng = np.random.default_rng((seed, STREAM))
        self._a = math.exp(-BLOCK_S / TAU_S)
        self._b = math.sqrt(1.0 - self._a * self._a)
        self._block = 0
        self._n = self.rng.standard_normal(2)

    def factors(self, t: float) -> tuple[float, float]:
        """(left, right) ground travel per counted travel at rig time t (t not decreasing)."""
        block = int(math.floor(max(0.0, t) / BLOCK_S))
        while self._block < block:
            self._n = self._a * self._n + self._b * self.rng.standard_normal(2)
            self._block += 1
        f = np.clip(1.0 + self.amount * self._n, 1.0 - MAX_SLIP, 1.0 + MAX_SLIP)
        return float(f[0]), float(f[1])
