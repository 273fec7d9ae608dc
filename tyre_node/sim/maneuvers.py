"""Named, parameterised driving manoeuvres: the driver of the simulated vehicle.

Each manoeuvre is a dataclass whose fields are its parameters (SI units, except fields
ending in `_deg` or `_kmh`, which are what the test standards quote). `command(obs)` returns
the steering-wheel angle and the total drive and brake torques for the vehicle state `obs`.
Everything is deterministic: the only randomness is the `rng` handed to `reset`, which the
simulator derives from the run's seed.

Steering-wheel angle is positive to the left (ISO 8855), so a positive angle turns left.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from tyre_node.sim.vehicle import VehicleParams, aero_drag

KMH = 1 / 3.6
NOMINAL_RADIUS = 0.31  # m, wheel radius the driver model uses to turn a force into a torque


@dataclass(frozen=True)
class Observation:
    """What the driver sees at time t."""

    t: float
    u: float
    v: float
    r: float
    x: float
    y: float
    psi: float
    speed: float
    sideslip: float
    ay: float


@dataclass(frozen=True)
class DriverCommand:
    steer_sw: float        # rad, steering-wheel angle, positive = left
    drive_torque: float    # N m, total at the wheels, >= 0
    brake_torque: float    # N m, total, >= 0


class SpeedController:
    """PI speed control through drive and brake torque, with drag feed-forward."""

    def __init__(self, vehicle: VehicleParams, kp: float = 0.8, ki: float = 0.2) -> None:
        self.p, self.kp, self.ki, self.integral = vehicle, kp, ki, 0.0

    def __call__(self, v_ref: float, speed: float, dt: float, a_ff: float = 0.0) -> tuple[float, float]:
        err = v_ref - speed
        self.integral = min(max(self.integral + err * dt, -5.0), 5.0)
        force = self.p.mass * (self.kp * err + self.ki * self.integral + a_ff) + aero_drag(self.p, speed)
        torque = force * NOMINAL_RADIUS
        return max(torque, 0.0), max(-torque, 0.0)


@dataclass
class Maneuver:
    """Base class: subclasses set the class variables and implement `command`."""

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    default_duration: ClassVar[float] = 10.0
    default_road: ClassVar[str] = "dry"
    initial_speed: float = 20.0  # m/s

    def reset(self, vehicle: VehicleParams, rng: np.random.Generator) -> None:
        self.vehicle = vehicle
        self.rng = rng
        self.speed_ctl = SpeedController(vehicle)

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        raise NotImplementedError

    def params(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}

    def sw(self, road_wheel_angle: float) -> float:
        """Steering-wheel angle for a road-wheel angle."""
        return road_wheel_angle * self.vehicle.steering_ratio


def _ramp(t: float, t0: float, rise: float) -> float:
    """0 before t0, linear to 1 over `rise` seconds."""
    if rise <= 0:
        return 1.0 if t >= t0 else 0.0
    return min(max((t - t0) / rise, 0.0), 1.0)


@dataclass
class SteadyCircle(Maneuver):
    name: ClassVar[str] = "steady_circle"
    description: ClassVar[str] = ("ISO 4138-like constant-radius circle, speed ramped slowly until the "
                                  "tyres saturate (radius held by a path-following driver)")
    default_duration: ClassVar[float] = 120.0
    radius: float = 40.0           # m
    direction: float = 1.0         # +1 left (anticlockwise), -1 right
    initial_speed: float = 5.0     # m/s
    acceleration: float = 0.12     # m/s^2, speed ramp rate
    max_speed: float = 25.0        # m/s
    path_bandwidth: float = 0.6    # rad/s, natural frequency of the radius error
    path_damping: float = 0.9

    def reset(self, vehicle: VehicleParams, rng: np.random.Generator) -> None:
        super().reset(vehicle, rng)
        if self.radius <= 0 or self.direction not in (-1.0, 1.0):
            raise ValueError("steady_circle needs radius > 0 and direction +1 or -1")
        self.centre = (0.0, self.direction * self.radius)  # start on the circle, tangent to x
        self.yaw_integral = 0.0

    def speed_reference(self, t: float) -> float:
        return min(self.initial_speed + self.acceleration * t, self.max_speed)

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        d = self.direction
        rx, ry = obs.x - self.centre[0], obs.y - self.centre[1]
        outside = math.hypot(rx, ry) - self.radius
        tangent = math.atan2(ry, rx) + d * math.pi / 2
        heading = obs.psi + obs.sideslip
        heading_err = math.remainder(tangent - heading, 2 * math.pi)
        v = max(obs.speed, 1.0)
        k1 = (self.path_bandwidth / v) ** 2
        k2 = 2 * self.path_damping * self.path_bandwidth / v
        curvature = d / self.radius + d * k1 * outside + k2 * heading_err  # path-error dynamics 2nd order
        yaw_err = v * curvature - obs.r
        self.yaw_integral = min(max(self.yaw_integral + 0.6 * yaw_err * dt, -0.3), 0.3)
        delta = self.vehicle.wheelbase * curvature + self.yaw_integral + 0.04 * yaw_err
        drive, brake = self.speed_ctl(self.speed_reference(obs.t), obs.speed, dt,
                                      a_ff=self.acceleration if obs.speed < self.max_speed else 0.0)
        return DriverCommand(self.sw(delta), drive, brake)


@dataclass
class StepSteer(Maneuver):
    name: ClassVar[str] = "step_steer"
    description: ClassVar[str] = "ISO 7401-like step steer at constant speed: fast steering ramp, then hold"
    default_duration: ClassVar[float] = 6.0
    initial_speed: float = 80 * KMH
    steer_deg: float = 30.0        # steering-wheel step, deg (+ = left); about 4 m/s^2 at 80 km/h
    t_step: float = 1.0            # s
    rise_time: float = 0.15        # s, ISO 7401: the ramp should take 0.2 s at most

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        steer = math.radians(self.steer_deg) * _ramp(obs.t, self.t_step, self.rise_time)
        drive, brake = self.speed_ctl(self.initial_speed, obs.speed, dt)
        return DriverCommand(steer, drive, brake)


@dataclass
class SineWithDwell(Maneuver):
    name: ClassVar[str] = "sine_with_dwell"
    description: ClassVar[str] = ("FMVSS 126 / UN R140-like sine with dwell: 0.7 Hz sine, 0.5 s dwell at "
                                  "the second peak, coasting")
    default_duration: ClassVar[float] = 6.0
    initial_speed: float = 80 * KMH
    amplitude_deg: float = 90.0    # steering-wheel, deg
    frequency: float = 0.7         # Hz
    dwell: float = 0.5             # s
    t_start: float = 1.0           # s

    def steer(self, t: float) -> float:
        tau = t - self.t_start
        quarter = 1 / (4 * self.frequency)
        amp = math.radians(self.amplitude_deg)
        if tau <= 0:
            return 0.0
        if tau < 3 * quarter:
            return amp * math.sin(2 * math.pi * self.frequency * tau)
        if tau < 3 * quarter + self.dwell:
            return -amp
        if tau < 4 * quarter + self.dwell:
            return amp * math.sin(2 * math.pi * self.frequency * (tau - self.dwell))
        return 0.0

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        if obs.t < self.t_start:  # hold speed until the manoeuvre, then coast (throttle released)
            drive, brake = self.speed_ctl(self.initial_speed, obs.speed, dt)
        else:
            drive, brake = 0.0, 0.0
        return DriverCommand(self.steer(obs.t), drive, brake)


@dataclass
class StraightBraking(Maneuver):
    name: ClassVar[str] = "braking"
    description: ClassVar[str] = ("straight-line braking from 100 km/h with brake torque ramped past wheel "
                                  "lock (no ABS), released gradually below 5 m/s")
    default_duration: ClassVar[float] = 6.0
    initial_speed: float = 100 * KMH
    brake_torque: float = 7000.0   # N m total: enough to lock the wheels on dry asphalt
    t_brake: float = 1.0           # s
    rise_time: float = 0.3         # s
    release_speed: float = 5.0     # m/s: the simulator is not a standstill model
    release_time: float = 0.5      # s, pedal release ramp (an abrupt release rings the tyre-wheel mode)

    def reset(self, vehicle: VehicleParams, rng: np.random.Generator) -> None:
        super().reset(vehicle, rng)
        self.t_release: float | None = None

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        if obs.t < self.t_brake:
            drive, brake = self.speed_ctl(self.initial_speed, obs.speed, dt)
            return DriverCommand(0.0, drive, brake)
        if self.t_release is None and obs.speed < self.release_speed:
            self.t_release = obs.t
        brake = self.brake_torque * _ramp(obs.t, self.t_brake, self.rise_time)
        if self.t_release is not None:
            brake *= 1.0 - _ramp(obs.t, self.t_release, self.release_time)
        return DriverCommand(0.0, 0.0, brake)


@dataclass
class StraightAcceleration(Maneuver):
    name: ClassVar[str] = "acceleration"
    description: ClassVar[str] = ("straight-line full-throttle launch from 5 m/s: the driven wheels spin "
                                  "up to large slip (no traction control)")
    default_duration: ClassVar[float] = 6.0
    initial_speed: float = 5.0
    drive_torque: float = 3500.0   # N m total (power-limited by the vehicle)
    t_start: float = 0.5
    rise_time: float = 0.2

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        if obs.t < self.t_start:
            drive, brake = self.speed_ctl(self.initial_speed, obs.speed, dt)
            return DriverCommand(0.0, drive, brake)
        return DriverCommand(0.0, self.drive_torque * _ramp(obs.t, self.t_start, self.rise_time), 0.0)


@dataclass
class Slalom(Maneuver):
    name: ClassVar[str] = "slalom"
    description: ClassVar[str] = "slalom through cones 18 m apart at 60 km/h (sinusoidal steering at constant speed)"
    default_duration: ClassVar[float] = 12.0
    initial_speed: float = 60 * KMH
    cone_spacing: float = 18.0     # m
    amplitude_deg: float = 45.0    # steering-wheel, deg
    t_start: float = 1.0
    fade_in: float = 1.0           # s, amplitude ramp so the mean heading stays near zero

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        freq = self.initial_speed / (2 * self.cone_spacing)   # one cone every half period
        tau = obs.t - self.t_start
        steer = 0.0 if tau <= 0 else (math.radians(self.amplitude_deg) * _ramp(obs.t, self.t_start, self.fade_in)
                                      * math.sin(2 * math.pi * freq * tau))
        drive, brake = self.speed_ctl(self.initial_speed, obs.speed, dt)
        return DriverCommand(steer, drive, brake)


@dataclass
class MuSplitBraking(StraightBraking):
    name: ClassVar[str] = "mu_split_braking"
    description: ClassVar[str] = ("straight braking from 80 km/h, left wheels on dry, right wheels on ice "
                                  "(low side locks); the driver counter-steers to hold the heading")
    default_duration: ClassVar[float] = 5.0
    default_road: ClassVar[str] = "mu_split"
    initial_speed: float = 80 * KMH
    brake_torque: float = 3000.0    # N m total: locks the icy side, not the dry side
    countersteer_gain: float = 0.3  # rad road-wheel per rad/s yaw rate (0 = steering held fixed)
    heading_gain: float = 0.5       # rad road-wheel per rad heading error

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        base = super().command(obs, dt)
        delta = -self.countersteer_gain * obs.r - self.heading_gain * obs.psi
        return DriverCommand(self.sw(delta), base.drive_torque, base.brake_torque)


@dataclass
class RandomExcitation(Maneuver):
    name: ClassVar[str] = "random"
    description: ClassVar[str] = ("random steering, throttle and brake segments over 5..35 m/s for training "
                                  "coverage (combined slip, lock-ups, wheel spin); seed-deterministic")
    default_duration: ClassVar[float] = 60.0
    initial_speed: float = 15.0
    min_speed: float = 5.0
    max_speed: float = 35.0
    max_lateral_accel: float = 7.0  # m/s^2, steady-state target of the largest steering segments
    segment_min: float = 2.0        # s
    segment_max: float = 6.0        # s
    brake_share: float = 0.25       # probability a segment starts with a brake pulse
    throttle_share: float = 0.2     # probability a segment starts with a full-throttle burst
    spin_guard: float = 0.2         # rad body sideslip beyond which the driver catches the slide
    # rad/s at the steering wheel, about 860 deg/s: a fast driver's hands (and a typical steering robot's
    # limit). Why: the catch below is an on/off rule, and at the guard's edge it toggled the command
    # between the random steer and the catch at every integration step (jumps of up to 7.5 rad, 129 of
    # them in 8 s at seed 19 on dry): no driver does that, and the plant's force then follows slips that
    # no 100 Hz sample can describe (the suite's dry-road Fy miss, docs/FUSION.md).
    max_steer_rate: float = 15.0
    # s for a foot to apply or release the whole brake or throttle. Why: the pulses began and ended as
    # steps, and the brake let go at once at min_speed, into the speed controller's drive: the wheel
    # went from locked to driven in one 10 ms sample and rang at 5 m/s.
    pedal_time: float = 0.15

    def reset(self, vehicle: VehicleParams, rng: np.random.Generator) -> None:
        super().reset(vehicle, rng)
        self.segment_end = 0.0
        self.noise = 0.0
        self.noise_rate = 0.0
        self.held: dict[str, float] = {}   # the last steering and pedal commands (`_slew`)

    def _new_segment(self, t: float) -> None:
        g = self.rng
        self.segment_start = t
        self.segment_end = t + g.uniform(self.segment_min, self.segment_max)
        self.v_target = g.uniform(self.min_speed, self.max_speed)
        self.ay_level = self.max_lateral_accel * g.uniform(0.0, 1.0) ** 0.7
        self.bandwidth = g.uniform(0.1, 1.2)               # Hz, steering content
        self.bias = g.uniform(-0.5, 0.5)                   # mean steering as a share of ay_level
        mode = g.uniform()
        self.pulse = "brake" if mode < self.brake_share else (
            "throttle" if mode < self.brake_share + self.throttle_share else "none")
        self.pulse_len = g.uniform(0.3, 1.5)
        self.pulse_torque = g.uniform(0.25, 1.0)           # share of the actuator's maximum

    def command(self, obs: Observation, dt: float) -> DriverCommand:
        if obs.t >= self.segment_end:
            self._new_segment(obs.t)
        # Critically damped 2nd-order filter of white noise; intensity 4/w gives unit variance.
        w = 2 * math.pi * self.bandwidth
        self.noise_rate += dt * (w * w * (2 / math.sqrt(w * dt) * self.rng.standard_normal()
                                          - self.noise) - 2 * w * self.noise_rate)
        self.noise += dt * self.noise_rate
        shape = min(max(self.noise + self.bias, -1.5), 1.5)
        v = max(obs.speed, 1.0)
        delta = self.ay_level * shape * (self.vehicle.wheelbase / v ** 2 + 0.002)  # neutral-steer + understeer
        if abs(obs.sideslip) > self.spin_guard:
            # catch the slide: point the front wheels along their velocity
            delta = obs.sideslip + self.vehicle.cg_to_front * obs.r / v
        drive, brake = self.speed_ctl(self.v_target, obs.speed, dt)
        in_pulse = obs.t - self.segment_start < self.pulse_len and abs(obs.sideslip) <= self.spin_guard
        if in_pulse and self.pulse == "brake" and obs.speed > self.min_speed:
            drive, brake = 0.0, self.pulse_torque * self.vehicle.max_brake_torque * 0.6
        elif in_pulse and self.pulse == "throttle" and obs.speed < self.max_speed:
            drive, brake = self.pulse_torque * self.vehicle.max_drive_torque, 0.0
        elif obs.speed < self.min_speed:
            brake = 0.0
        return DriverCommand(self._slew("steer", self.sw(delta), self.max_steer_rate, dt),
                             self._pedal("drive", drive, self.vehicle.max_drive_torque, dt),
                             self._pedal("brake", brake, self.vehicle.max_brake_torque, dt))

    def _pedal(self, name: str, torque: float, full: float, dt: float) -> float:
        """A pedal's torque, at most `full`, moving from none to full in `pedal_time`."""
        return self._slew(name, min(torque, full), full / self.pedal_time, dt)

    def _slew(self, name: str, target: float, rate: float, dt: float) -> float:
        """`target`, reached at most at `rate` per second from the last command (the first is taken as is)."""
        held = self.held.get(name, target)
        held += min(max(target - held, -rate * dt), rate * dt)
        self.held[name] = held
        return held


MANEUVERS: dict[str, type[Maneuver]] = {
    cls.name: cls for cls in (SteadyCircle, StepSteer, SineWithDwell, StraightBraking, StraightAcceleration,
                              Slalom, MuSplitBraking, RandomExcitation)
}


def make_maneuver(name: str, **params: float | str) -> Maneuver:
    """Build a manoeuvre by name; parameter values may be strings (from the command line)."""
    try:
        cls = MANEUVERS[name]
    except KeyError:
        raise ValueError(f"unknown manoeuvre {name!r}; choose one of: {', '.join(MANEUVERS)}") from None
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for key, value in params.items():
        if key not in fields:
            raise ValueError(f"manoeuvre {name} has no parameter {key!r}; it has: {', '.join(fields)}")
        try:
            kwargs[key] = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"parameter {key} must be a number, got {value!r}") from None
        if not math.isfinite(kwargs[key]):
            raise ValueError(f"parameter {key} must be finite")
    return cls(**kwargs)


def describe_maneuvers() -> list[str]:
    """One line per manoeuvre: name, default duration and description."""
    width = max(map(len, MANEUVERS))
    return [f"{name:<{width}}  {cls.default_duration:6.1f} s  {cls.description}" for name, cls in MANEUVERS.items()]
