"""A simulated DC feed drive with its own speed controller, sensors and faults.

The true drive follows eq. 2-3 exactly: over each control substep (the
drive's controller runs ``substeps`` times per telemetry step T) the voltage
U and the load M are held, and the state advances by the zero-order-hold
discretisation of the linear model, x+ = Ad x + Bd [U, M], taken from the
matrix exponential of the augmented matrix [[A, B], [0, 0]].

The controller is what a servo drive has: a PI current loop whose zero
cancels the electrical pole R/L, inside a PI speed loop, with back-EMF,
speed and acceleration feed-forward, current and voltage limits from the
profile, a speed demand clipped to the speed limit, and anti-windup by
conditional integration.  It is tuned from the profile's nominal motor,
which is all the drive's commissioning knew, and it reads the true current
and speed: its own sensors are not the telemetry channels of eq. 8, so a
sensor fault misleads the diagnosis, not the drive.

The telemetry of step k, at t_k = k T, holds the readings y(k) = x(t_k)
(1 + e) of eq. 8 (e ~ N(0, (h/3)^2) per channel) after any sensor faults,
the planned speed omega*(k+1), and U(k), the mean voltage the drive applies
over [t_k, t_k+1): the input that takes x(k) to x(k+1) in eq. 4.  U is
given exactly, as a drive reports its own PWM command, whose error is far
below the sensors'.  The true state x(t_k) comes along for tests.

A simulator advances a batch of N independent drives at once: per-run true
parameters are arrays of shape (N,), each run has its own faults and its
own noise generator; all runs share the profile and the trajectory.
Seeding: an int seed s gives run i the generator of
``SeedSequence(s).spawn(N)[i]``; a sequence of N seeds gives run i
``default_rng(seeds[i])``, so a batch with seeds [a, b] reproduces the
single runs with seeds [a] and [b] (to rounding: numpy's vector loops may
sum in another order for another batch size).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from .faults import NEVER, PARAMETERS, Fault, FaultSchedule
from .profile import DriveProfile, MotorParameters
from .trajectory import Trajectory

TAYLOR_ORDER = 13
TAYLOR_NORM = 0.5
"""expm scales its argument to an infinity norm <= TAYLOR_NORM, where the
Taylor series cut after TAYLOR_ORDER terms errs by about 1e-15 relative."""

CURRENT_BANDWIDTH_PER_TICK = 0.25
"""Current-loop crossover times the control substep: fast, yet far from the
instability of a sampled loop at 2."""
SPEED_BANDWIDTH_SHARE = 1.0 / 6.0
"""Speed-loop crossover as a share of the current loop's, so that the current
loop looks like a short lag to the speed loop."""
SPEED_INTEGRAL_CORNER = 0.25
"""Speed PI corner as a share of the speed crossover; about 60 degrees of phase margin."""

NOISE_BLOCK = 512
"""Telemetry steps whose noise and references are drawn at once, to keep
per-step work inside numpy; fixed so that noise streams do not depend on it."""


def expm(a) -> np.ndarray:
    """exp(a) of a square matrix or of a stack (..., n, n), by scaling and squaring.

    Each matrix is divided by 2^s so that its infinity norm is at most
    TAYLOR_NORM, exponentiated by a Horner-evaluated Taylor series, and
    squared s times.
    """
    a = np.asarray(a, dtype=float)
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ValueError(f"expm needs square matrices (..., n, n); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("expm needs finite entries")
    n = a.shape[-1]
    stack = a.reshape(-1, n, n)
    norm = np.abs(stack).sum(axis=-1).max(axis=-1, initial=0.0)
    squarings = np.ceil(np.log2(np.maximum(norm, TAYLOR_NORM) / TAYLOR_NORM)).astype(int)
    scaled = stack / (2.0**squarings)[:, None, None]
    eye = np.eye(n)
    result = eye + scaled / TAYLOR_ORDER
    for k in range(TAYLOR_ORDER - 1, 0, -1):
        result = eye + scaled @ result / k
    for i in range(int(squarings.max(initial=0))):
        more = squarings > i
        result[more] = result[more] @ result[more]
    return result.reshape(a.shape)


@dataclass(frozen=True)
class Discretisation:
    """x+ = a x + b U + c M over one tick for each run: a (N, 3, 3), b and c (N, 3).

    ``rest_decay`` and ``rest_gain`` advance the current alone, I+ = decay I
    + gain U, for a shaft held at rest by a jam.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    rest_decay: np.ndarray
    rest_gain: np.ndarray


def zero_order_hold(p: dict[str, np.ndarray], tick: float) -> Discretisation:
    """The exact discretisation of eq. 2-3 with U and M held for ``tick`` s; p holds (N,) arrays."""
    runs = np.broadcast(*p.values()).shape
    f = np.zeros(runs + (5, 5))
    f[..., 0, 0] = -p["R"] / p["L"]
    f[..., 0, 1] = -p["kE"] / p["L"]
    f[..., 1, 0] = p["kM"] / p["J"]
    f[..., 1, 1] = -p["kfr"] / p["J"]
    f[..., 2, 1] = 1.0
    f[..., 0, 3] = 1.0 / p["L"]
    f[..., 1, 4] = -1.0 / p["J"]
    e = expm(f * tick)
    electrical = -p["R"] * tick / p["L"]
    return Discretisation(
        a=e[..., :3, :3],
        b=e[..., :3, 3],
        c=e[..., :3, 4],
        rest_decay=np.exp(electrical),
        rest_gain=-np.expm1(electrical) / p["R"],
    )


@dataclass(frozen=True)
class ControllerGains:
    """PI gains of the cascade: current loop (V/A, V/(A*s)), speed loop (A*s/rad, A/rad)."""

    kp_current: float
    ki_current: float
    kp_speed: float
    ki_speed: float

    @classmethod
    def tuned(cls, motor: MotorParameters, tick: float) -> "ControllerGains":
        """Gains for the nominal ``motor`` with the controller running every ``tick`` s.

        Current loop: Kp = L*wc, Ki = R*wc puts the PI zero on the pole R/L,
        leaving the open loop wc/s.  Speed loop, on the plant kM/(J s):
        Kp = J*ws/kM with its integral corner at SPEED_INTEGRAL_CORNER*ws.
        """
        wc = CURRENT_BANDWIDTH_PER_TICK / tick
        ws = SPEED_BANDWIDTH_SHARE * wc
        kp_speed = motor.J * ws / motor.kM
        return cls(motor.L * wc, motor.R * wc, kp_speed, kp_speed * SPEED_INTEGRAL_CORNER * ws)


@dataclass(frozen=True)
class Telemetry:
    """What the simulator reports; see the module docstring for the meaning of each field.

    From ``step``: one sample, ``time`` and ``planned_speed`` floats, the
    rest arrays of shape (N,).  From ``run``: ``time`` and ``planned_speed``
    of shape (steps,), the rest (N, steps).
    """

    time: np.ndarray
    current: np.ndarray
    speed: np.ndarray
    position: np.ndarray
    planned_speed: np.ndarray
    voltage: np.ndarray
    true_current: np.ndarray
    true_speed: np.ndarray
    true_position: np.ndarray


_PER_RUN = ("current", "speed", "position", "voltage", "true_current", "true_speed", "true_position")


class DriveSimulator:
    """A batch of ``runs`` drives of one profile following one trajectory.

    ``true_motor`` is the drive as it really is (default: the profile's
    motor); its fields may be floats or arrays of shape (runs,).
    ``faults`` is a sequence of ``Fault`` for every run, or one such
    sequence per run.  ``seed``: see the module docstring.  Each call of
    ``step`` or ``run`` continues where the last one stopped.
    """

    def __init__(
        self,
        profile: DriveProfile,
        trajectory: Trajectory,
        *,
        runs: int = 1,
        true_motor: MotorParameters | None = None,
        faults: Sequence[Fault] | Sequence[Sequence[Fault]] = (),
        seed: int | np.random.SeedSequence | Sequence | None = None,
        substeps: int = 10,
    ) -> None:
        if runs < 1:
            raise ValueError(f"a batch needs at least 1 run; got {runs}")
        if substeps < 1:
            raise ValueError(f"the controller needs at least 1 substep per step; got {substeps}")
        self.profile = profile
        self.trajectory = trajectory
        self.runs = runs
        self.substeps = substeps
        self.tick = profile.step / substeps
        self._base = _per_run_parameters(profile.motor if true_motor is None else true_motor, runs)
        self._schedule = FaultSchedule(_faults_per_run(faults, runs), self.tick)
        self._generators = _generators(seed, runs)
        self._sigma = np.array(profile.accuracy.as_tuple()) / 3.0
        gains = ControllerGains.tuned(profile.motor, self.tick)
        self._kp_speed, self._ki_speed_tick = gains.kp_speed, gains.ki_speed * self.tick
        self._kp_current, self._ki_current_tick = gains.kp_current, gains.ki_current * self.tick
        self._current, self._speed, self._position = np.zeros(runs), np.zeros(runs), np.zeros(runs)
        self._speed_integral, self._current_integral = np.zeros(runs), np.zeros(runs)
        # [I, omega, phi increment] = step_matrix @ [I, omega, U, M], one (3, 4) matrix per run
        self._step_matrix = np.empty((3, 4, runs))
        self._step_inputs = np.empty((4, runs))
        self._rest_decay, self._rest_gain = np.empty(runs), np.empty(runs)
        self._params: dict[str, np.ndarray] | None = None
        self._update_drive(0)
        self._steps_done = 0
        self._block_start = -NOISE_BLOCK

    def step(self) -> Telemetry:
        """The next telemetry sample; arrays of shape (N,)."""
        values = self._advance()
        return Telemetry(**values)

    def run(self, n_steps: int) -> Telemetry:
        """The next ``n_steps`` telemetry samples; per-run arrays of shape (N, n_steps)."""
        first = self._steps_done
        out = {name: np.empty((n_steps, self.runs)) for name in _PER_RUN}
        planned = np.empty(n_steps)
        for k in range(n_steps):
            values = self._advance()
            for name in _PER_RUN:
                out[name][k] = values[name]
            planned[k] = values["planned_speed"]
        time = np.arange(first, first + n_steps) * self.profile.step
        return Telemetry(time=time, planned_speed=planned, **{n: a.T for n, a in out.items()})

    def _advance(self) -> dict:
        """Measure at t_k, then drive the batch over [t_k, t_k+1)."""
        k = self._steps_done
        if k - self._block_start >= NOISE_BLOCK:
            self._refill(k)
        row = k - self._block_start
        noise = self._noise[row]
        readings = {
            "current": self._current * (1.0 + self._sigma[0] * noise[0]),
            "speed": self._speed * (1.0 + self._sigma[1] * noise[1]),
            "position": self._position * (1.0 + self._sigma[2] * noise[2]),
        }
        first_tick = k * self.substeps
        if self._schedule.has_sensor_faults:
            self._schedule.apply_sensor_faults(first_tick, readings)
        values = {
            "time": k * self.profile.step,
            **readings,
            "planned_speed": self._planned[row],
            "true_current": self._current,
            "true_speed": self._speed,
            "true_position": self._position,
        }
        voltage_sum = np.zeros(self.runs)
        for j in range(self.substeps):
            voltage_sum += self._substep(first_tick + j, row * self.substeps + j)
        values["voltage"] = voltage_sum / self.substeps
        self._steps_done = k + 1
        return values

    def _refill(self, k0: int) -> None:
        """Draw the noise and sample the references of the NOISE_BLOCK steps from k0."""
        n = self.substeps
        t = np.arange(k0 * n, (k0 + NOISE_BLOCK) * n) * self.tick
        w = self.trajectory.speed(t)
        a = self.trajectory.acceleration(t)
        # A demand beyond the speed limit is clipped, and its ramp with it.
        w_max = self.profile.limits.speed
        a = np.where(np.abs(w) > w_max, 0.0, a)
        w = np.clip(w, -w_max, w_max)
        m = self.profile.motor
        self._ref_speed = w.tolist()
        self._ref_current = ((m.J * a + m.kfr * w) / m.kM).tolist()
        self._ref_load = self.trajectory.load(t).tolist()
        self._planned = self.trajectory.planned_speed(NOISE_BLOCK, self.profile.step, first=k0).tolist()
        # (step, channel, run): one row per step, contiguous over the batch
        noise = np.stack([g.standard_normal((NOISE_BLOCK, 3)) for g in self._generators])
        self._noise = np.ascontiguousarray(noise.transpose(1, 2, 0))
        self._block_start = k0

    def _substep(self, tick: int, i: int) -> np.ndarray:
        """One control period: the cascade sets U, the drive advances; returns U."""
        if tick >= self._next_event:
            self._update_drive(tick)
        limits = self.profile.limits
        w = self._speed
        e_speed = self._ref_speed[i] - w
        i_demand = self._kp_speed * e_speed + self._speed_integral + self._ref_current[i]
        i_command = np.minimum(np.maximum(i_demand, -limits.current), limits.current)
        # Anti-windup by conditional integration: an integral waits while a limit
        # cuts its loop's command in the direction of its error.
        integrate = e_speed * (i_demand - i_command) <= 0.0
        self._speed_integral = self._speed_integral + self._ki_speed_tick * e_speed * integrate
        e_current = i_command - self._current
        u_demand = self._kp_current * e_current + self._current_integral + self.profile.motor.kE * w
        u = np.minimum(np.maximum(u_demand, -limits.voltage), limits.voltage)
        integrate = e_current * (u_demand - u) <= 0.0
        self._current_integral = self._current_integral + self._ki_current_tick * e_current * integrate
        load = self._load_scale * self._ref_load[i]
        if self._any_jam:
            self._jammed_step(u, load)
        else:
            self._current, self._speed, self._position = self._linear_step(u, load)
        return u

    def _linear_step(self, u, load):
        z = self._step_inputs
        z[0], z[1], z[2], z[3] = self._current, self._speed, u, load
        out = np.einsum("ijn,jn->in", self._step_matrix, z)
        return out[0], out[1], self._position + out[2]

    def _jammed_step(self, u, load) -> None:
        """A step with a jam: Coulomb friction of ``_jam`` N*m with stiction.

        A shaft at rest stays held while the motor's torque against the load
        is within the jam torque; a moving shaft is braked by it, and a
        speed that would cross zero within the step stops at zero instead.
        """
        jam, jammed = self._jam, self._jammed
        i, w = self._current, self._speed
        drive = self._params["kM"] * i - load
        direction = np.where(w != 0.0, np.sign(w), np.sign(drive))
        held = jammed & (w == 0.0) & (np.abs(drive) <= jam)
        current, speed, position = self._linear_step(u, load + jam * direction)
        speed = np.where(jammed & (direction * speed < 0.0), 0.0, speed)
        self._current = np.where(held, self._rest_decay * i + self._rest_gain * u, current)
        self._speed = np.where(held, 0.0, speed)
        self._position = np.where(held, self._position, position)

    def _update_drive(self, tick: int) -> None:
        """Apply the drive faults active at ``tick``; rediscretise the runs whose parameters moved."""
        effects = self._schedule.drive_effects(tick)
        params = {name: self._base[name] * effects.factors[name] for name in PARAMETERS}
        if self._params is None:
            changed = np.ones(self.runs, dtype=bool)
        else:
            changed = np.logical_or.reduce([params[n] != self._params[n] for n in PARAMETERS])
        if changed.any():
            d = zero_order_hold({n: v[changed] for n, v in params.items()}, self.tick)
            matrices = np.concatenate((d.a[:, :, :2], d.b[:, :, None], d.c[:, :, None]), axis=2)
            self._step_matrix[:, :, changed] = matrices.transpose(1, 2, 0)
            self._rest_decay[changed], self._rest_gain[changed] = d.rest_decay, d.rest_gain
        self._params = params
        self._jam = effects.jam_torque
        self._jammed = self._jam > 0.0
        self._any_jam = bool(self._jammed.any())
        self._load_scale = effects.load_scale
        events = self._schedule.events
        later = events[events > tick]
        self._next_event = int(later[0]) if later.size else NEVER


def _per_run_parameters(motor: MotorParameters, runs: int) -> dict[str, np.ndarray]:
    """The fields of ``motor`` as arrays of shape (runs,), checked for physical sense."""
    out = {}
    for field in fields(MotorParameters):
        value = np.asarray(getattr(motor, field.name), dtype=float)
        if value.shape not in ((), (runs,)):
            raise ValueError(f"true_motor.{field.name} has shape {value.shape}; expected a float or ({runs},)")
        may_be_zero = field.name == "kfr"
        if not np.all(np.isfinite(value)) or np.any(value < 0.0 if may_be_zero else value <= 0.0):
            sense = "finite and >= 0" if may_be_zero else "finite and > 0"
            raise ValueError(f"true_motor.{field.name} must be {sense}; got {value}")
        out[field.name] = np.broadcast_to(value, (runs,)).copy()
    return out


def _faults_per_run(faults, runs: int) -> list[tuple[Fault, ...]]:
    """One tuple of faults per run from either form ``DriveSimulator`` accepts."""
    faults = list(faults)
    if all(isinstance(f, Fault) for f in faults):
        return [tuple(faults)] * runs
    if len(faults) == runs and all(all(isinstance(f, Fault) for f in run) for run in faults):
        return [tuple(run) for run in faults]
    raise ValueError(f"faults must be a sequence of Fault for every run, or {runs} such sequences")


def _generators(seed, runs: int) -> list[np.random.Generator]:
    if seed is None or isinstance(seed, (int, np.integer, np.random.SeedSequence)):
        sequence = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        return [np.random.default_rng(child) for child in sequence.spawn(runs)]
    seeds = list(seed)
    if len(seeds) != runs:
        raise ValueError(f"seed must be an int or one seed per run ({runs}); got {len(seeds)} seeds")
    return [np.random.default_rng(s) for s in seeds]
