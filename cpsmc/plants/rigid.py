"""The rigid-body cart (``plant=pymunk``): a pymunk world of chassis, two driven
axles, ground contact with friction, and a pendulum on a pivot.

=========  ======================================================  =========
item       meaning                                                 unit
=========  ======================================================  =========
state      [θ, θ̇, y, ẏ]: pendulum angle from upright (+ leans      rad, rad/s,
           towards +y), its rate, pivot position and velocity       m, m/s
input      u, the cart force the controller asks for, held for a   N
           control period; ``drivetrain=motors`` turns it into
           one voltage per axle, ``ideal`` pushes the chassis
dt         physics step (default 1 ms), pymunk's solver settings   s
           fixed explicitly: deterministic for a given config
ends       ``fell`` past metrics.theta_limit or when the pendulum  —
           touches the ground; ``aborted`` when a wheel leaves
           the ground or the cart leaves the track
=========  ======================================================  =========

Correspondence with the analytic ``upright`` model: the pendulum's mass ``m``
sits at ``l`` from the pivot with a small inertia ``J`` about its centre of
mass (a 1 cm bob; the analytic model's point mass is ``J = 0``); ``M`` is the
whole cart *including* the wheels. With ``drivetrain=ideal`` and
``ground_friction=0`` the wheels slide and the equations of motion are those
of :mod:`cpsmc.core.model` (upright) up to J; the tests check trajectories against
``plant=ode plant.model=upright``. With friction the wheels roll and add
``2 I_w / r²`` to the cart's apparent mass (about 10 % with the defaults): a
real model error the controller must tolerate, as on a real cart.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cpsmc.common.checks import positive, require_non_negative, require_positive
from cpsmc.common.schema import schema_from
from cpsmc.core.drivetrain import DCMotor, Drivetrain
from cpsmc.core.metrics import MetricsAccumulator
from cpsmc.core.model import CartPoleParams
from cpsmc.core.scenarios import Scenario, schedule
from cpsmc.numerics import kernels
from cpsmc.plants.base import Plant
from cpsmc.plants.ode import PlantConfig

DRIVETRAINS = ("motors", "ideal")
GROUND_HALF_LENGTH = 1000.0  # m: the track is this long either side of 0


@dataclasses.dataclass(frozen=True)
class RigidCartParams:
    """Geometry and contact of the rigid-body cart (SI units).

    J: pendulum inertia about its centre of mass (kg·m²); rod_length: pivot
    to tip (m, for ground contact and drawing); wheel_mass, wheel_inertia:
    per axle (a pair of wheels, kg and kg·m²), part of M; wheel_radius (m);
    wheelbase: distance between the axles (m; long and low, 0.5 m x 0.04 m,
    because the section 3.2 gains ask for about 3 g at t = 0); chassis_height (m);
    ground_friction: Coulomb coefficient wheel/ground (0: wheels slide; the
    default 3 is grippy, like the paper's ODE contacts; 1.0 is rubber on
    concrete, where the section 3.2 gains slip and limit-cycle);
    iterations: pymunk solver iterations; lift_tolerance: height of a wheel
    above the ground that counts as leaving it (m).
    """

    J: float = 1.0e-5
    rod_length: float = 0.45
    wheel_mass: float = 0.1
    wheel_inertia: float = 8.0e-5
    wheel_radius: float = 0.04
    wheelbase: float = 0.5
    chassis_height: float = 0.04
    ground_friction: float = 3.0
    iterations: int = 20
    lift_tolerance: float = 0.005

    def __post_init__(self):
        require_positive(self, ("J", "rod_length", "wheel_mass", "wheel_inertia", "wheel_radius",
                                "wheelbase", "chassis_height", "lift_tolerance"))
        require_non_negative(self, ("ground_friction",))
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"iterations: must be an integer >= 1, got {self.iterations!r}")


MotorConfig = schema_from(
    DCMotor, "MotorConfig",
    """One geared DC motor per axle (cpsmc.core.drivetrain.DCMotor): R (Ω), K_t (N·m/A),
    K_e (V·s/rad), gear (motor turns per wheel turn), V_max (V), b_m (N·m·s/rad)
    and tau_c (N·m): viscous and Coulomb friction at the shaft.""", __name__)

PymunkPlantConfig = schema_from(
    RigidCartParams, "PymunkPlantConfig",
    """Rigid-body cart; the model is upright. Beyond the analytic keys, the
    fields of RigidCartParams (J, rod_length, wheels, ground_friction, solver
    iterations, lift_tolerance), drivetrain (motors | ideal: the force acts on
    the chassis directly) and motor.""",
    __name__,
    bases=(PlantConfig,),
    extra=[("backend", str, dataclasses.field(default="pymunk")),
           ("model", str, dataclasses.field(default="upright")),
           ("dt", float, dataclasses.field(default=1e-3)),
           ("drivetrain", str, dataclasses.field(default="motors")),
           ("motor", MotorConfig, dataclasses.field(default_factory=MotorConfig))])

RIGID_CART_KEYS = tuple(f.name for f in dataclasses.fields(RigidCartParams))


class RigidBodyCart(Plant):
    """The pymunk cart. ``advance`` holds the force command for n physics steps."""

    name = "pymunk"
    Config = PymunkPlantConfig

    @classmethod
    def design_params(cls, pcfg, params: CartPoleParams) -> CartPoleParams:
        """What a designer who knows the wheels writes down: with rolling wheels
        (ground_friction > 0) the cart's apparent mass is M + 2 I_w / r²
        (``pcfg``: the typed ``config.plant``, a :class:`PymunkPlantConfig`)."""
        if pcfg.ground_friction > 0:
            positive("wheel_radius", pcfg.wheel_radius)
            positive("wheel_inertia", pcfg.wheel_inertia)
            return dataclasses.replace(params, M=params.M + 2 * pcfg.wheel_inertia / pcfg.wheel_radius ** 2)
        return params

    @classmethod
    def from_config(cls, pcfg, design, scenario: Scenario, x0) -> "RigidBodyCart":
        """The cart of ``pcfg`` (the typed ``config.plant``, a :class:`PymunkPlantConfig`)."""
        if pcfg.model != "upright":
            raise ValueError(f"model: must be upright (the rigid-body pendulum stands up; the printed "
                             f"model hangs), got {pcfg.model!r}")
        params = CartPoleParams(**{k: getattr(pcfg, k) for k in ("m", "M", "l", "g", "b_cart", "b_pivot")})
        return cls(params, RigidCartParams(**{k: getattr(pcfg, k) for k in RIGID_CART_KEYS}), pcfg.dt,
                   drivetrain=pcfg.drivetrain, motor=DCMotor(**dataclasses.asdict(pcfg.motor)), x0=x0, scenario=scenario)

    log_topic = "/drivetrain/motors"
    log_title = "cpsmc.Drivetrain"
    log_fields = (("V_front", "front motor voltage, V"), ("V_rear", "rear motor voltage, V"),
                  ("i_front", "front motor current, A"), ("i_rear", "rear motor current, A"),
                  ("saturated", "axles whose voltage was clamped this period (0-2)"),
                  ("slip_front", "front wheel rim speed minus ground speed, m/s"),
                  ("slip_rear", "rear wheel rim speed minus ground speed, m/s"))

    def __init__(self, params: CartPoleParams, cart: RigidCartParams, dt: float,
                 drivetrain: str = "motors", motor: DCMotor | None = None,
                 x0=(0.1, 0.0, 0.0, 0.0), scenario: Scenario | None = None):
        positive("dt", dt)
        if drivetrain not in DRIVETRAINS:
            raise ValueError(f"drivetrain: must be one of {list(DRIVETRAINS)}, got {drivetrain!r}")
        chassis_mass = params.M - 2 * cart.wheel_mass
        if chassis_mass <= 0:
            raise ValueError(f"wheel_mass: two axles of {cart.wheel_mass:g} kg leave no chassis "
                             f"mass in M = {params.M:g} kg")
        self.params, self.cart, self.dt = params, cart, float(dt)
        self.drivetrain_kind = drivetrain
        self.motor = motor or DCMotor()
        self.drivetrain = Drivetrain(self.motor, cart.wheel_radius)
        self.scenario = scenario or Scenario()
        self.events = schedule(self.scenario, params, self.dt)
        self._boundaries = {int(k): j for j, k in enumerate(self.events.k) if k > 0}
        self.x0 = np.asarray(x0, dtype=np.float64).copy()
        if self.x0.shape != (4,) or not np.all(np.isfinite(self.x0)):
            raise ValueError(f"x0: need four finite numbers [theta, dtheta, y, dy], got {x0!r}")
        self._chassis_mass = chassis_mass
        self.reset()

    # --- world ---------------------------------------------------------------------
    def reset(self) -> None:
        """Build the world at the initial state x0."""
        import pymunk  # here: registering plant=pymunk's schema (every start) needs no pymunk

        p, c = self.params, self.cart
        space = pymunk.Space()
        space.gravity = (0.0, -p.g)
        space.iterations = c.iterations
        space.collision_slop = 1e-4          # m (pymunk's default 0.1 assumes pixels)
        space.collision_bias = (1.0 - 0.1) ** 60
        space.damping = 1.0                  # no hidden drag
        space.sleep_time_threshold = math.inf
        space.solver_mode = pymunk.SolverMode.BASELINE
        ground = pymunk.Segment(space.static_body, (-GROUND_HALF_LENGTH, 0.0),
                                (GROUND_HALF_LENGTH, 0.0), 0.0)
        ground.friction = 1.0
        space.add(ground)

        theta0, dtheta0, y0, dy0 = (float(v) for v in self.x0)
        r, h = c.wheel_radius, c.chassis_height
        width = c.wheelbase + 2 * r
        cart_filter = pymunk.ShapeFilter(group=1)
        chassis_y = r + h / 2
        chassis = pymunk.Body(self._chassis_mass, self._chassis_mass * (width ** 2 + h ** 2) / 12)
        chassis.position = (y0, chassis_y)
        chassis.velocity = (dy0, 0.0)
        box = pymunk.Poly.create_box(chassis, (width, h))
        box.filter = cart_filter
        box.friction = 0.5
        space.add(chassis, box)

        wheels = []
        for side in (+1, -1):  # front (+y side), rear
            wheel = pymunk.Body(c.wheel_mass, c.wheel_inertia)
            wheel.position = (y0 + side * c.wheelbase / 2, r)
            wheel.velocity = (dy0, 0.0)
            wheel.angular_velocity = -dy0 / r if c.ground_friction > 0 else 0.0
            tyre = pymunk.Circle(wheel, r)
            tyre.friction = c.ground_friction
            tyre.filter = cart_filter
            axle = pymunk.PivotJoint(chassis, wheel, (side * c.wheelbase / 2, -h / 2), (0.0, 0.0))
            axle.collide_bodies = False
            space.add(wheel, tyre, axle)
            wheels.append(wheel)

        self._pivot_local = (0.0, h / 2)
        pivot_world = (y0, chassis_y + h / 2)
        pend = pymunk.Body(p.m, c.J)
        pend.position = (pivot_world[0] + p.l * math.sin(theta0), pivot_world[1] + p.l * math.cos(theta0))
        pend.angle = -theta0
        pend.angular_velocity = -dtheta0
        pend.velocity = (dy0 + p.l * math.cos(theta0) * dtheta0, -p.l * math.sin(theta0) * dtheta0)
        pivot = pymunk.PivotJoint(chassis, pend, self._pivot_local, (0.0, -p.l))
        pivot.collide_bodies = False
        space.add(pend, pivot)

        self.space, self.chassis, self.wheels, self.pendulum = space, chassis, wheels, pend
        self.k = 0
        self._V = np.zeros(2)
        self._current = np.zeros(2)
        self._actuated_at = -1
        self._accel = (0.0, 0.0)
        self._x = self._read_state()

    def _read_state(self) -> np.ndarray:
        pend, ch = self.pendulum, self.chassis
        pivot = ch.local_to_world(self._pivot_local)
        v = ch.velocity_at_local_point(self._pivot_local)
        return np.array([-pend.angle, -pend.angular_velocity, pivot.x, v.x])

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    def accelerations(self) -> tuple[float, float]:
        return self._accel

    def wheel_angle(self, radius: float) -> float:
        """The rear wheel's angle (rad): the encoder sits on the rear axle, so
        wheel slip shows up as position error, as on a real cart."""
        return -self.wheels[1].angle

    def set_voltages(self, volts) -> None:
        """Motor voltages (V) from outside (a motor driver node), held until the
        next call; bypasses the drivetrain's force inversion."""
        vmax = self.motor.V_max
        self._V = np.clip(np.asarray(volts, dtype=float), -vmax, vmax)
        self._actuated_at = self.k

    def wheel_speeds(self) -> np.ndarray:
        """Wheel speeds (rad/s), positive when rolling towards +y."""
        return np.array([-w.angular_velocity for w in self.wheels])

    def disturbance_at(self, k: int) -> float:
        return self.events.force_at(k)

    def _apply_mass_change(self, j: int) -> None:
        """The scenario's segment j begins: scale the bodies to its masses."""
        before, after = self.events.params[j - 1], self.events.params[j]
        f_cart, f_pend = after.M / before.M, after.m / before.m
        for body in (self.chassis, *self.wheels):
            body.mass, body.moment = body.mass * f_cart, body.moment * f_cart
        self.pendulum.mass, self.pendulum.moment = self.pendulum.mass * f_pend, self.pendulum.moment * f_pend

    # --- stepping -------------------------------------------------------------------
    def actuate(self, u: float) -> None:
        """Motor voltages for the force u (N) at the present wheel speeds, held
        until the next command."""
        if self.drivetrain_kind == "motors":
            self._V = self.drivetrain.voltages(u, self.wheel_speeds())
        self._actuated_at = self.k

    def advance(self, u: float, n: int, metrics: MetricsAccumulator) -> tuple[int, int]:
        motors = self.drivetrain_kind == "motors"
        if self._actuated_at != self.k:
            self.actuate(u)
        ch, pend, space, dt = self.chassis, self.pendulum, self.space, self.dt
        b_cart, b_pivot = self.params.b_cart, self.params.b_pivot
        acc, band = metrics.acc, metrics.settle_band
        x = self._x
        for i in range(n):
            k = self.k
            j = self._boundaries.get(k)
            if j is not None:
                self._apply_mass_change(j)
            fx = self.events.force_at(k) - b_cart * ch.velocity.x
            torque_chassis = 0.0
            if motors:
                for j, wheel in enumerate(self.wheels):
                    tau, self._current[j] = self.motor.wheel_torque(self._V[j], -wheel.angular_velocity)
                    wheel.torque = -tau      # forward torque turns the wheel clockwise
                    torque_chassis += tau    # and its reaction acts on the chassis
            else:
                fx += u
            if b_pivot:
                tau_p = -b_pivot * (pend.angular_velocity - ch.angular_velocity)
                pend.torque = tau_p
                torque_chassis -= tau_p
            ch.force = (fx, 0.0)
            ch.torque = torque_chassis
            theta0, y0 = x[0], x[2]
            dtheta0, dy0 = x[1], x[3]
            space.step(dt)
            self.k = k + 1
            x = self._x = self._read_state()
            self._accel = ((x[1] - dtheta0) / dt, (x[3] - dy0) / dt)
            kernels.accumulate_step(acc, theta0, y0, x, u, dt, band)
            status = self._status(x, metrics)
            if status != kernels.ST_RUNNING:
                return i + 1, status
        return n, kernels.ST_RUNNING

    def _status(self, x: np.ndarray, metrics: MetricsAccumulator) -> int:
        status = kernels.check_status(x, metrics.theta_limit, metrics.y_limit)
        if status != kernels.ST_RUNNING:
            return status
        c = self.cart
        pivot_height = self.chassis.local_to_world(self._pivot_local).y
        if pivot_height + c.rod_length * math.cos(x[0]) <= 0.0:
            return kernels.ST_HIT_GROUND
        for wheel in self.wheels:
            if wheel.position.y > c.wheel_radius + c.lift_tolerance:
                return kernels.ST_WHEEL_LIFTED
        if abs(x[2]) > GROUND_HALF_LENGTH - c.wheelbase:
            return kernels.ST_OFF_TRACK
        return kernels.ST_RUNNING

    # --- log -------------------------------------------------------------------------
    def write_log_extra(self, row: np.ndarray) -> None:
        """The drivetrain columns (``log_fields``) of one log row."""
        r = self.cart.wheel_radius
        vx = self.chassis.velocity.x
        row[0], row[1] = self._V
        row[2], row[3] = self._current
        row[4] = float(self.drivetrain.saturated.sum()) if self.drivetrain_kind == "motors" else 0.0
        for j, wheel in enumerate(self.wheels):
            row[5 + j] = -wheel.angular_velocity * r - vx
