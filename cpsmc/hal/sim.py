"""``hal=sim``: the control loop senses a simulated plant through its sensors.

With ``hal.sensors=ideal`` the true state passes through (no observer: the
earlier runs, bit for bit). With ``realistic`` the controller sees the
estimate of :class:`cpsmc.hal.estimator.StateEstimator` fed by
:class:`cpsmc.hal.sensors.SimSensors`; the log gets ``/estimate/state``.
"""

from __future__ import annotations

import numpy as np

from cpsmc.hal.estimator import StateEstimator
from cpsmc.hal.sensors import SensorSpec, SimSensors


class SensorObserver:
    """Sensors + estimator between a plant and the controller (sim time)."""

    log_topic = "/estimate/state"
    log_title = "cpsmc.Estimate"
    log_fields = (("theta", "estimated pendulum angle, rad"), ("dtheta", "estimated rate, rad/s"),
                  ("y", "estimated cart position, m"), ("dy", "estimated cart velocity, m/s"),
                  ("gyro", "gyro reading, rad/s"), ("accel_t", "accelerometer, tangential, m/s^2"),
                  ("accel_u", "accelerometer, axial, m/s^2"), ("counts", "encoder counts"))

    def __init__(self, plant, spec: SensorSpec, rng: np.random.Generator, g: float, Ts: float):
        self.sensors = SimSensors(plant, spec, rng, g, realistic=True)
        self.estimator = StateEstimator(spec, Ts, g)
        self._last = None

    def measure(self) -> np.ndarray:
        enc, imu = self.sensors.read()
        self._last = (enc, imu)
        return self.estimator.update(enc, imu).copy()

    def after_step(self) -> None:
        self.sensors.record()

    def write_log_extra(self, row: np.ndarray) -> None:
        row[:4] = self.estimator.x
        if self._last is None:
            row[4:] = np.nan
            return
        enc, imu = self._last
        row[4:] = (imu.gyro, imu.accel_t, imu.accel_u, enc.counts)
