"""IMU readings → measured tilt: offsets, fusion, and surviving a flaky I²C bus.

A failed read never stops the platform (the servos don't need the IMU); it
makes the measurement unavailable (null on the wire) until reads work again.
"""

from __future__ import annotations

import logging

from tiltfw.fusion import GravityFilter, ImuOffsets, tilt_from_gravity
from tiltfw.mpu9250 import MPU9250, Identity, ImuError, ImuSample

log = logging.getLogger(__name__)


class TiltSensor:
    def __init__(
        self,
        imu: MPU9250 | None,
        offsets: ImuOffsets,
        time_constant_s: float,
        direction_min_tilt_deg: float,
        error: str | None = None,
    ) -> None:
        self.imu = imu
        self.offsets = offsets
        self.calibrated = offsets != ImuOffsets()
        self._filter = GravityFilter(time_constant_s)
        self._dir_min = direction_min_tilt_deg
        self._last_t: float | None = None
        self.error = error if imu is None else None
        self.raw: ImuSample | None = None  # last reading, before offsets
        self.corrected: ImuSample | None = None
        self.measured: tuple[float, float | None] | None = None

    @property
    def identity(self) -> Identity | None:
        return self.imu.identity if self.imu else None

    def update(self, now: float) -> ImuSample | None:
        if self.imu is None:
            return None
        try:
            raw = self.imu.read()
        except ImuError as e:
            if self.error is None:
                log.error("%s", e)
            self.error = str(e)
            self.measured = None
            self._filter.reset()
            self._last_t = None
            return None
        if self.error is not None:
            log.info("IMU reads work again")
            self.error = None
        dt = 0.0 if self._last_t is None else now - self._last_t
        self._last_t = now
        self.raw = raw
        self.corrected = self.offsets.apply(raw)
        g = self._filter.update(self.corrected.accel_g, self.corrected.gyro_dps, dt)
        tilt, direction = tilt_from_gravity(g)
        self.measured = (tilt, direction if tilt >= self._dir_min else None)
        return raw

    def set_offsets(self, offsets: ImuOffsets) -> None:
        self.offsets = offsets
        self.calibrated = True
        self._filter.reset()  # the old estimate was built with the old offsets
