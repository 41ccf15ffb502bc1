"""A cart for tests: the skeleton backend of docs/backend.md (run as the docs
print it) around a fake device that is an analytic plant with simulated
sensors, registered as ``hal=fakecart`` by the tests that need it."""

import dataclasses
import re
from pathlib import Path
from typing import Optional

import numpy as np

from cpsmc.config.compose import CartConfig
from cpsmc.numerics import kernels

DOCS = Path(__file__).resolve().parents[1] / "docs" / "backend.md"


def skeleton() -> type:
    """``MyCart`` as docs/backend.md defines it (its first Python block)."""
    block = re.findall(r"```python\n(.*?)```", DOCS.read_text(), re.S)[0]
    namespace: dict = {}
    exec(compile(block, str(DOCS), "exec"), namespace)
    return namespace["MyCart"]


MyCart = skeleton()


class _NullMetrics:
    acc = np.zeros(kernels.N_ACC)
    settle_band, theta_limit, y_limit = 0.005, np.inf, np.inf


class FakeDevice:
    """The driver object the skeleton talks to: each sample request advances
    the plant one control period under the held voltages (DC-motor model),
    then samples encoder and IMU; from ``silent_from`` (s) no sample comes."""

    def __init__(self, exp, silent_from: Optional[float] = None):
        from cpsmc.core.drivetrain import DCMotor
        from cpsmc.hal.sensors import SensorSpec, SimSensors

        self.plant, self.settings = exp.plant, exp.settings
        self.sensors = SimSensors(exp.plant, SensorSpec(), np.random.default_rng(0), exp.design_model.params.g)
        self.motor, self.volts, self.silent_from = DCMotor(), np.zeros(2), silent_from
        self.sample, self.stopped, self.started = None, None, False

    def hello(self):
        return True

    def now(self):
        return self.plant.t

    def request_sample(self):
        if self.started:
            for _ in range(self.settings.n_sub):
                omega = self.plant.state[3] / 0.04
                force = sum(self.motor.wheel_torque(v, omega)[0] for v in self.volts) / 0.04
                self.plant.advance(force, 1, _NullMetrics())
                self.sensors.record()
        self.started = True
        silent = self.silent_from is not None and self.plant.t >= self.silent_from - 1e-9
        self.sample = None if silent else self.sensors.read()

    def encoder_counts(self):
        return None if self.sample is None else self.sample[0].counts

    def imu(self):
        if self.sample is None:
            return None
        imu = self.sample[1]
        return imu.gyro, imu.accel_t, imu.accel_u

    def driver_ok(self):
        return True

    def set_voltages(self, volts):
        self.volts = np.array(volts)

    def latch_stop(self, reason):
        self.stopped = reason
        self.volts[:] = 0.0

    def bye(self):
        pass


@dataclasses.dataclass
class FakeCartConfig(CartConfig):
    """hal=fakecart: silent_from: the device stops sampling then (s; null: never)."""

    name: str = "fakecart"
    silent_from: Optional[float] = None


class FakeCart(MyCart):
    name = "fakecart"
    Config = FakeCartConfig

    @classmethod
    def from_config(cls, hal_config: FakeCartConfig, exp) -> "FakeCart":
        return cls(FakeDevice(exp, hal_config.silent_from))
