"""Vehicle parameters and the pure-numpy pieces of the vehicle model.

The body is planar (longitudinal u, lateral v, yaw r in the body frame: x forward, y left,
z up, ISO 8855), the four wheels spin about their axles, and wheel loads follow quasi-static
longitudinal and lateral load transfer with a roll-stiffness split. Everything here is
numpy; the tyre forces come from `plant.py` and the time loop lives in `integrator.py`.

Wheel order is always fl, fr, rl, rr.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class VehicleParams:
    """A mid-size front-wheel-drive saloon (C/D segment, e.g. a 1.5 t family car).

    Figures are typical published values for that class (Milliken & Milliken, Race Car Vehicle
    Dynamics, ch. 18; Gillespie, Fundamentals of Vehicle Dynamics, ch. 6 & 8). With the book's
    205/60R15 tyre (FNOMIN 4000 N) the static front wheel load is 4088 N, close to nominal.
    """

    mass: float = 1500.0                  # kg, with driver
    yaw_inertia: float = 2500.0           # kg m^2 (about 0.93 * m * a * b)
    wheelbase: float = 2.70               # m
    cg_to_front: float = 1.20             # m, a; b = wheelbase - a
    track_front: float = 1.55             # m
    track_rear: float = 1.53              # m
    cg_height: float = 0.55               # m
    roll_axis_height: float = 0.10        # m, mean roll-centre height under the CG
    roll_stiffness: float = 80_000.0      # N m/rad, front + rear (about 4.6 deg/g roll gradient)
    roll_stiffness_front_share: float = 0.60  # share of the lateral load transfer on the front axle
    load_transfer_lag: float = 0.03       # s, first-order lag standing in for body pitch/roll dynamics
    wheel_inertia: float = 1.0            # kg m^2 per wheel: tyre IYY 0.74 + rim, hub, brake disc
    steering_ratio: float = 15.5          # steering-wheel angle / road-wheel angle (parallel steer)
    max_road_wheel_angle: float = math.radians(35.0)  # rad
    static_camber_front: float = math.radians(-1.0)   # rad, automotive sign: negative = top inward
    static_camber_rear: float = math.radians(-1.5)    # rad, automotive sign
    roll_camber_gain_front: float = 0.8   # d(camber to road)/d(body roll): wheel leans with the body
    roll_camber_gain_rear: float = 0.6
    drag_area: float = 0.65               # m^2, Cd * A
    air_density: float = 1.2              # kg/m^3
    drive_front_share: float = 1.0        # 1 = front-wheel drive, 0 = rear-wheel drive
    brake_front_share: float = 0.70       # brake torque share on the front axle
    max_drive_torque: float = 3500.0      # N m, total at the wheels (first gear)
    max_power: float = 110_000.0          # W at the wheels
    rev_limit_speed: float = 15.0         # m/s: driven wheels spin at most max(this, rev_limit_ratio*V)/R
    rev_limit_ratio: float = 1.5          # (engine rev limiter in the gear a driver would be in)
    max_brake_torque: float = 12_000.0    # N m, total
    gravity: float = GRAVITY

    def __post_init__(self) -> None:
        checks = {
            "mass": self.mass > 0, "yaw_inertia": self.yaw_inertia > 0,
            "wheelbase": self.wheelbase > 0, "cg_to_front": 0 < self.cg_to_front < self.wheelbase,
            "track_front": self.track_front > 0, "track_rear": self.track_rear > 0,
            "cg_height": self.cg_height >= 0, "wheel_inertia": self.wheel_inertia > 0,
            "steering_ratio": self.steering_ratio > 0, "load_transfer_lag": self.load_transfer_lag >= 0,
            "roll_stiffness_front_share": 0 <= self.roll_stiffness_front_share <= 1,
            "drive_front_share": 0 <= self.drive_front_share <= 1,
            "brake_front_share": 0 <= self.brake_front_share <= 1,
            "roll_stiffness": self.roll_stiffness > self.mass * self.gravity
            * (self.cg_height - self.roll_axis_height),
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid vehicle parameters: {', '.join(bad)}")

    @property
    def cg_to_rear(self) -> float:
        return self.wheelbase - self.cg_to_front

    @property
    def weight(self) -> float:
        return self.mass * self.gravity

    @property
    def wheel_x(self) -> np.ndarray:
        """Longitudinal wheel-centre positions from the CG, m (fl, fr, rl, rr)."""
        a, b = self.cg_to_front, self.cg_to_rear
        return np.array([a, a, -b, -b])

    @property
    def wheel_y(self) -> np.ndarray:
        """Lateral wheel-centre positions from the CG, m (y left)."""
        tf, tr = self.track_front / 2, self.track_rear / 2
        return np.array([tf, -tf, tr, -tr])

    @property
    def side(self) -> np.ndarray:
        """+1 for left wheels, -1 for right wheels."""
        return np.array([1.0, -1.0, 1.0, -1.0])

    def static_loads(self) -> np.ndarray:
        """Wheel loads at rest, N: the axle share of the weight from the CG position."""
        front = self.weight * self.cg_to_rear / self.wheelbase / 2
        rear = self.weight * self.cg_to_front / self.wheelbase / 2
        return np.array([front, front, rear, rear])

    def static_camber_iso(self) -> np.ndarray:
        """Static inclination angle per wheel in ISO-W (positive = wheel top leans to the right).

        Negative automotive camber (top inward) is a positive ISO angle on a left wheel and a
        negative one on a right wheel.
        """
        auto = np.array([self.static_camber_front] * 2 + [self.static_camber_rear] * 2)
        return -self.side * auto

    def roll_camber_gain(self) -> np.ndarray:
        return np.array([self.roll_camber_gain_front] * 2 + [self.roll_camber_gain_rear] * 2)


@dataclass
class BodyState:
    """Planar body state: velocities in the body frame, pose in the road frame."""

    u: float                  # m/s, forward velocity of the CG
    v: float = 0.0            # m/s, lateral velocity of the CG (y left)
    r: float = 0.0            # rad/s, yaw rate (positive = turning left)
    x: float = 0.0            # m, road-frame position
    y: float = 0.0            # m
    psi: float = 0.0          # rad, heading
    omega: list[float] = field(default_factory=lambda: [0.0] * 4)  # rad/s wheel spin (+ = forward)

    @property
    def speed(self) -> float:
        return math.hypot(self.u, self.v)

    @property
    def sideslip(self) -> float:
        """Body sideslip angle beta at the CG, rad."""
        return math.atan2(self.v, abs(self.u)) if self.speed > 1e-9 else 0.0


def wheel_center_velocity(u: float, v: float, r: float, x_i: float, y_i: float,
                          steer: float) -> tuple[float, float]:
    """Wheel-centre velocity (Vx, Vy) in the wheel's ISO-W axes (x along the wheel heading, y left).

    Rigid-body kinematics v_i = v_cg + r x r_i in the body frame, rotated by the steer angle.
    """
    vxb = u - r * y_i
    vyb = v + r * x_i
    c, sn = math.cos(steer), math.sin(steer)
    return vxb * c + vyb * sn, -vxb * sn + vyb * c


def kinematic_slips(vx: float, vy: float, omega: float, re: float, v_guard: float) -> tuple[float, float]:
    """ISO-W practical slips from the wheel-centre velocity and the wheel spin.

    kappa = (omega*Re - Vx)/|Vx| going forward (SAE J670 / ISO 8855 longitudinal slip), with
    |Vx| floored at `v_guard` so it stays finite near standstill. Rolling backwards the MF
    convention (MFeval, MF-Tyre) keeps kappa = -1 for a locked wheel and mirrors Fx itself,
    so the denominator takes the sign of Vx: kappa = -Vsx/Vx. tan(alpha) = Vy/|Vx|: alpha is
    the angle from the wheel heading to the wheel-centre velocity, so with the TNO .tir sign
    convention (PKY1 < 0) a positive alpha gives a negative Fy.
    """
    kappa = (omega * re - vx) / math.copysign(max(abs(vx), v_guard), vx)
    alpha = math.atan2(vy, abs(vx))
    return kappa, alpha


def wheel_to_body(fx: float, fy: float, steer: float) -> tuple[float, float]:
    """Rotate a tyre force from the wheel axes into the body axes."""
    c, sn = math.cos(steer), math.sin(steer)
    return fx * c - fy * sn, fx * sn + fy * c


def wheel_loads(p: VehicleParams, fx_body_total: float, fy_body_total: float) -> np.ndarray:
    """Quasi-static wheel loads from the ground-plane tyre force sums, N (fl, fr, rl, rr).

    The tyre forces act at the ground, `cg_height` below the CG, so the pitch moment
    h*sum(Fx) moves h*sum(Fx)/L from the front to the rear axle and the roll moment h*sum(Fy)
    moves load to the outer wheels, split between the axles by the roll-stiffness share. The
    transfers are antisymmetric, so the four loads always sum to the weight (no aero lift).
    Loads are floored at zero (wheel lift); only then does the sum exceed the weight.
    """
    h, L = p.cg_height, p.wheelbase
    d_long = h * fx_body_total / L / 2                      # per wheel, off the front, onto the rear
    roll_moment = h * fy_body_total                           # > 0 in a left turn: right wheels gain
    d_front = p.roll_stiffness_front_share * roll_moment / p.track_front
    d_rear = (1 - p.roll_stiffness_front_share) * roll_moment / p.track_rear
    front = p.weight * p.cg_to_rear / L / 2
    rear = p.weight * p.cg_to_front / L / 2
    return np.array([max(front - d_long - d_front, 0.0), max(front - d_long + d_front, 0.0),
                     max(rear + d_long - d_rear, 0.0), max(rear + d_long + d_rear, 0.0)])


def roll_angle(p: VehicleParams, ay: float) -> float:
    """Quasi-static body roll, rad, positive = leaning right (ISO, right-hand about x).

    Moment balance about the roll axis: K_phi*phi = m*ay*h' + m*g*h'*phi, h' = CG height above
    the roll axis; a left turn (ay > 0) rolls the body to the right.
    """
    h_arm = p.cg_height - p.roll_axis_height
    return p.mass * ay * h_arm / (p.roll_stiffness - p.mass * p.gravity * h_arm)


def inclination_angles(p: VehicleParams, phi: float) -> np.ndarray:
    """Wheel inclination to the road, ISO-W: static camber plus roll camber."""
    return p.static_camber_iso() + p.roll_camber_gain() * phi


def aero_drag(p: VehicleParams, u):
    """Aerodynamic drag force along body x, N (opposes motion); u may be an array."""
    return 0.5 * p.air_density * p.drag_area * u * abs(u)


def split_torques(p: VehicleParams, drive_total: float,
                  brake_total: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-wheel drive and brake torque, N m: open differentials split each axle equally."""
    df = p.drive_front_share * drive_total / 2
    dr = (1 - p.drive_front_share) * drive_total / 2
    bf = p.brake_front_share * brake_total / 2
    br = (1 - p.brake_front_share) * brake_total / 2
    return (df, df, dr, dr), (bf, bf, br, br)


def spin_update(omega: float, torque: float, brake: float, inertia: float, dt: float,
                stiffness: float = 0.0) -> float:
    """One step of wheel spin with a Coulomb brake that can lock the wheel but never reverse it.

    I*domega/dt = T_drive - Rl*Fx + My - T_brake*sign(omega). `stiffness` = Rl*dFx/domega (N m s)
    makes the tyre torque implicit (linearised backward Euler): without it the wheel-slip mode,
    time constant I*|Vx|/(Re^2*Kxk), well under 1 ms at walking pace, would blow up the step.
    The brake is applied implicitly too (it removes at most |omega|), so a locked wheel stays at
    zero without chattering.
    """
    free = omega + dt * torque / (inertia + dt * max(stiffness, 0.0))
    return math.copysign(max(abs(free) - dt * brake / inertia, 0.0), free)
