"""The simulation loop: fixed-step, deterministic, pure numpy (no ROS).

Each internal step (1 kHz by default):
1. the driver (manoeuvre) reads the vehicle state and commands steering, drive and brake;
2. wheel-centre velocities from rigid-body kinematics, kinematic slips kappa and alpha;
3. wheel loads from quasi-static load transfer (tyre force sums, lagged by the
   suspension time constant), camber from static camber plus roll camber;
4. road mu at each wheel's road position, then the plant tyre (relaxation + MF);
5. semi-implicit Euler update of the body (u, v, r, then pose) and the wheel spins.

Output samples are taken every `internal_rate / rate` steps, at exactly k / rate seconds, and
hold the state and the reference force of the same instant. `simulate()` returns a whole
run as arrays; `Simulator.next_sample()` produces one sample at a time (the ROS publisher).
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from tyre_node.contract import WHEELS, WRENCH_CHANNELS
from tyre_node.physics.state import CHANNEL_FIELDS, FIELD_CHANNELS
from tyre_node.sim.maneuvers import Maneuver, Observation, make_maneuver
from tyre_node.sim.plant import ROADS, PlantConfig, TyrePlant, road
from tyre_node.sim.vehicle import (
    BodyState,
    VehicleParams,
    aero_drag,
    inclination_angles,
    kinematic_slips,
    roll_angle,
    spin_update,
    split_torques,
    wheel_center_velocity,
    wheel_loads,
    wheel_to_body,
)

# the state channels the sim publishes (no turn slip), in this order (the bags' layout)
ALL_CHANNELS: tuple[str, ...] = tuple(FIELD_CHANNELS[f] for f in ("kappa", "alpha", "Fz", "gamma", "Vx",
                                                                  "road_friction", "omega", "P"))
VEHICLE_SIGNALS: tuple[str, ...] = ("u", "v", "r", "x", "y", "psi", "speed", "sideslip", "ax", "ay",
                                    "steer", "steer_sw", "drive_torque", "brake_torque")
REV_LIMIT_FADE = 0.2  # share of the rev limit over which the drive fades out (`Simulator._actuators`)
V_GUARD = 1.0  # m/s: |Vx| floor in the slip-ratio denominator (the MF low-speed boundary VXLOW is 1 m/s)


@dataclass
class Sample:
    """One output instant: states and references of all four wheels, and the body signals."""

    t: float
    states: np.ndarray            # (4, n_channels), channel order `Simulator.channels`
    reference: np.ndarray         # (4, 6) measured wrench Fx, Fy, Fz, Mx, My, Mz (with sensor noise)
    reference_clean: np.ndarray   # (4, 6) the noise-free plant wrench
    vehicle: np.ndarray           # (len(VEHICLE_SIGNALS),)


@dataclass
class SimResult:
    """A whole run as arrays; index [k, i] is sample k of wheel i (order `wheels`)."""

    t: np.ndarray                 # (N,) s
    wheels: tuple[str, ...]
    channels: tuple[str, ...]
    states: np.ndarray            # (N, 4, n_channels)
    reference: np.ndarray         # (N, 4, 6)
    reference_clean: np.ndarray   # (N, 4, 6)
    vehicle: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def channel(self, name: str) -> np.ndarray:
        """(N, 4) array of one state channel."""
        return self.states[:, :, self.channels.index(name)]

    def force(self, name: str, clean: bool = False) -> np.ndarray:
        """(N, 4) array of one reference wrench component (Fx, Fy, Fz, Mx, My, Mz)."""
        src = self.reference_clean if clean else self.reference
        return src[:, :, WRENCH_CHANNELS.index(name)]

    def __len__(self) -> int:
        return len(self.t)


class Simulator:
    """The vehicle + plant + driver, stepped at a fixed internal rate."""

    def __init__(self, maneuver: Maneuver | str = "random", *, seed: int = 0, rate: float = 100.0,
                 road_name: str | None = None, plant: PlantConfig | None = None, vehicle: VehicleParams | None = None,
                 internal_rate: float = 1000.0, start_time: float = 0.0) -> None:
        if not (rate > 0 and math.isfinite(rate)) or not (internal_rate > 0 and math.isfinite(internal_rate)):
            raise ValueError("rate and internal_rate must be positive")
        self.maneuver = make_maneuver(maneuver) if isinstance(maneuver, str) else maneuver
        self.p = vehicle or VehicleParams()
        self.rate = float(rate)
        self.substeps = max(1, math.ceil(internal_rate / rate - 1e-9))
        self.dt = 1.0 / (self.rate * self.substeps)
        self.road_name = road_name or self.maneuver.default_road
        self.friction = road(self.road_name)
        self.plant_config = plant or PlantConfig()
        self.plant = TyrePlant(self.plant_config, len(WHEELS))
        self.channels = tuple(c for c in ALL_CHANNELS
                              if not (c == FIELD_CHANNELS["road_friction"] and self.plant_config.hide_road_friction))
        self.seed = int(seed)
        driver_seq, noise_seq = np.random.SeedSequence(self.seed).spawn(2)
        self.noise_rng = np.random.default_rng(noise_seq)
        self.maneuver.reset(self.p, np.random.default_rng(driver_seq))
        self.start_time = float(start_time)
        self.step_count = 0
        self._init_state()

    @property
    def time(self) -> float:
        """Simulation time of the next step, s (exact multiple of dt from the start)."""
        return self.start_time + self.step_count * self.dt

    def _init_state(self) -> None:
        p, u0 = self.p, float(self.maneuver.initial_speed)
        # wheel geometry and static camber as python floats: the step loop runs on scalars
        self.wx, self.wy = p.wheel_x.tolist(), p.wheel_y.tolist()
        self.gamma0, self.gamma_gain = p.static_camber_iso().tolist(), p.roll_camber_gain().tolist()
        self.state = BodyState(u=u0)
        fz = p.static_loads()
        gamma = inclination_angles(p, 0.0)
        vx = np.full(4, u0)
        mu = [self.friction.mu_at(x, y, 0.0) for x, y in zip(*self._wheel_xy(), strict=True)]
        self.re = [0.3] * 4
        for _ in range(3):  # free rolling: omega = Vx/Re, Re depends (weakly) on omega
            self.state.omega = [u0 / re for re in self.re]
            self.re = self.plant.prime(fz, vx, self.state.omega, gamma, mu).re
        self.state.omega = [u0 / re for re in self.re]
        self.fx_ground = 0.0   # lagged tyre force sums driving the load transfer, N
        self.fy_ground = 0.0
        self.ay = 0.0
        lag = p.load_transfer_lag
        self.lag_gain = 1.0 - math.exp(-self.dt / lag) if lag > 0 else 1.0  # exact first-order lag

    def _wheel_xy(self) -> tuple[list[float], list[float]]:
        """Road-frame wheel-centre positions."""
        s = self.state
        c, sn = math.cos(s.psi), math.sin(s.psi)
        return ([s.x + c * x - sn * y for x, y in zip(self.wx, self.wy, strict=True)],
                [s.y + sn * x + c * y for x, y in zip(self.wx, self.wy, strict=True)])

    def _observe(self, t: float) -> Observation:
        s = self.state
        return Observation(t=t, u=s.u, v=s.v, r=s.r, x=s.x, y=s.y, psi=s.psi, speed=s.speed,
                           sideslip=s.sideslip, ay=self.ay)

    def _step(self, record: bool) -> Sample | None:
        p, s, dt = self.p, self.state, self.dt
        t = self.time
        tm = t - self.start_time
        cmd = self.maneuver.command(self._observe(tm), dt)
        delta = min(max(cmd.steer_sw / p.steering_ratio, -p.max_road_wheel_angle), p.max_road_wheel_angle)
        steer = (delta, delta, 0.0, 0.0)
        fz = wheel_loads(p, self.fx_ground, self.fy_ground).tolist()
        phi = roll_angle(p, self.fy_ground / p.mass)
        xs, ys = self._wheel_xy()
        vx, kappa, alpha, gamma, mu, dk = [0.0] * 4, [0.0] * 4, [0.0] * 4, [0.0] * 4, [0.0] * 4, [0.0] * 4
        for i in range(4):
            vx[i], vy = wheel_center_velocity(s.u, s.v, s.r, self.wx[i], self.wy[i], steer[i])
            kappa[i], alpha[i] = kinematic_slips(vx[i], vy, s.omega[i], self.re[i], V_GUARD)
            dk[i] = self.re[i] / max(abs(vx[i]), V_GUARD)   # d kappa / d omega
            gamma[i] = self.gamma0[i] + self.gamma_gain[i] * phi
            mu[i] = self.friction.mu_at(xs[i], ys[i], tm)
        out = self.plant.evaluate(fz, kappa, alpha, gamma, vx, s.omega, mu, dt, re=self.re, dkappa_domega=dk)
        wrench, rl = out.rows, out.rl

        fx_sum = fy_sum = yaw_moment = 0.0
        for i in range(4):
            fxb, fyb = wheel_to_body(wrench[i][0], wrench[i][1], steer[i])
            fx_sum += fxb
            fy_sum += fyb
            yaw_moment += self.wx[i] * fyb - self.wy[i] * fxb + wrench[i][5]
        ax = (fx_sum - aero_drag(p, s.u)) / p.mass
        ay = fy_sum / p.mass
        drive, brake = self._actuators(cmd.drive_torque, cmd.brake_torque)

        sample = None
        if record:
            states = self._state_matrix(kappa, alpha, fz, gamma, vx, mu, s.omega)
            vehicle = np.array([s.u, s.v, s.r, s.x, s.y, s.psi, s.speed, s.sideslip, ax, ay, delta,
                                cmd.steer_sw, drive, brake])
            clean = out.wrench
            sample = Sample(t=t, states=states, reference=self.plant.measure(clean, self.noise_rng),
                            reference_clean=clean, vehicle=vehicle)

        drive_w, brake_w = split_torques(p, drive, brake)
        # I*domega/dt = T_drive - Rl*Fx + My - T_brake: Fx acts at the contact patch, Rl below the axle
        s.omega = [spin_update(s.omega[i], drive_w[i] - rl[i] * wrench[i][0] + wrench[i][4], brake_w[i],
                               p.wheel_inertia, dt, rl[i] * out.dfx_domega[i]) for i in range(4)]
        u, v, r = s.u, s.v, s.r
        s.u = u + dt * (ax + v * r)
        s.v = v + dt * (ay - u * r)
        s.r = r + dt * yaw_moment / p.yaw_inertia
        c, sn = math.cos(s.psi), math.sin(s.psi)
        s.x += dt * (s.u * c - s.v * sn)
        s.y += dt * (s.u * sn + s.v * c)
        s.psi += dt * s.r
        self.fx_ground += self.lag_gain * (fx_sum - self.fx_ground)
        self.fy_ground += self.lag_gain * (fy_sum - self.fy_ground)
        self.ay = ay
        self.re = out.re
        self.step_count += 1
        return sample

    def _actuators(self, drive_cmd: float, brake_cmd: float) -> tuple[float, float]:
        """Saturate the driver's torques: powertrain torque, power and rev limits; brake limit.

        The rev limiter fades the drive out as the driven wheels' circumferential speed nears
        max(rev_limit_speed, rev_limit_ratio*V), to none at that limit: wheel spin stays in the
        range a real engine allows (slip at most 2 at a 5 m/s launch, 0.5 at speed) instead of
        growing without bound. It fades over the top REV_LIMIT_FADE of the limit rather than cutting:
        a cut at the limit switched the drive on and off at every other integration step while a
        wheel spun (a 3-step limit cycle of +-0.02 in slip at 10 m/s on wet), which the published
        100 Hz samples alias. Over the fade the wheel-speed loop's gain per step,
        dt T_max / (I * fade * limit / R), stays well below 1, so it settles without ringing.
        """
        p, w = self.p, self.state.omega
        w_driven = p.drive_front_share * (w[0] + w[1]) / 2 + (1 - p.drive_front_share) * (w[2] + w[3]) / 2
        re = sum(self.re) / 4
        drive = min(max(drive_cmd, 0.0), p.max_drive_torque, p.max_power / max(abs(w_driven), 1.0))
        limit = max(p.rev_limit_speed, p.rev_limit_ratio * self.state.speed)
        drive *= min(max((limit - abs(w_driven) * re) / (REV_LIMIT_FADE * limit), 0.0), 1.0)
        return drive, min(max(brake_cmd, 0.0), p.max_brake_torque)

    def _state_matrix(self, kappa, alpha, fz, gamma, vx, mu, omega) -> np.ndarray:
        fields = {"kappa": kappa, "alpha": alpha, "Fz": fz, "gamma": gamma, "Vx": vx, "road_friction": mu,
                  "omega": omega, "P": [self.plant.pressure] * 4}
        return np.array([fields[CHANNEL_FIELDS[c]] for c in self.channels], dtype=float).T.copy()

    def next_sample(self) -> Sample:
        """Advance to the next output instant and return the sample taken at its start."""
        sample = self._step(record=True)
        for _ in range(self.substeps - 1):
            self._step(record=False)
        if sample is None:
            raise RuntimeError("the recording step returned no sample")
        return sample

    def meta(self) -> dict:
        """Provenance of the run: everything needed to reproduce it."""
        tir = self.plant.tir_path
        return {"maneuver": self.maneuver.name, "params": self.maneuver.params(), "seed": self.seed,
                "rate": self.rate, "internal_rate": self.rate * self.substeps, "road": self.road_name,
                "road_description": ROADS[self.road_name][1],
                "plant": self.plant_config.describe(),
                "plant_tir_sha256": hashlib.sha256(tir.read_bytes()).hexdigest(),
                "vehicle": asdict(self.p), "wheels": list(WHEELS), "channels": list(self.channels)}


def simulate(maneuver: Maneuver | str = "random", duration: float | None = None, rate: float = 100.0,
             seed: int = 0, road_name: str | None = None, plant: PlantConfig | None = None,
             vehicle: VehicleParams | None = None, internal_rate: float = 1000.0,
             params: dict | None = None) -> SimResult:
    """Run a manoeuvre offline and return every sample as arrays (no ROS needed).

    `maneuver` is a name (with `params` overriding its defaults) or a Maneuver instance;
    `duration` defaults to the manoeuvre's own. The same arguments give bit-identical output.
    """
    if isinstance(maneuver, str):
        maneuver = make_maneuver(maneuver, **(params or {}))
    elif params:
        raise ValueError("params apply only when the manoeuvre is given by name")
    duration = maneuver.default_duration if duration is None else float(duration)
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError("duration must be positive")
    sim = Simulator(maneuver, seed=seed, rate=rate, road_name=road_name, plant=plant, vehicle=vehicle,
                    internal_rate=internal_rate)
    n = max(1, int(round(duration * rate)))
    t = np.empty(n)
    states = np.empty((n, len(WHEELS), len(sim.channels)))
    ref = np.empty((n, len(WHEELS), 6))
    clean = np.empty((n, len(WHEELS), 6))
    veh = np.empty((n, len(VEHICLE_SIGNALS)))
    for k in range(n):
        smp = sim.next_sample()
        t[k], states[k], ref[k], clean[k], veh[k] = smp.t, smp.states, smp.reference, smp.reference_clean, smp.vehicle
    return SimResult(t=t, wheels=WHEELS, channels=sim.channels, states=states, reference=ref,
                     reference_clean=clean, vehicle={name: veh[:, i] for i, name in enumerate(VEHICLE_SIGNALS)},
                     meta=sim.meta())
