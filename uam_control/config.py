"""Typed, validated configuration: the one source of every default.

The defaults live in ``config/uam.yaml`` (ROS 2 params-file form, every value
under ``/**: ros__parameters:`` so that each node picks what it declares).
Controller gain profiles (``config/profile_*.yaml``) and user files are laid
over it, in order, key by key. The result is a tree of frozen dataclasses;
every field carries its unit and allowed range in ``metadata`` and a bad value
fails with one :class:`ConfigError` naming the parameter, the value and the
range. No field has a Python default: a value missing from the YAML is an
error, so a default cannot drift between two places.

The same dataclasses are used by the core, the nodes (which declare the
flattened keys as ROS parameters), the launcher and the tests.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from uam_control import registry
from uam_control.params import ConfigError, Range, check_text, param, resolve_check

#: The paper's two cases: what ``uam-case --case all``, the in-process report and the study
#: run by default.
PAPER_CASES = ("case1", "case2")
#: Every case: the paper's and ``hover`` (station keeping: the arm holds its start point while
#: the base is disturbed; the benchmark's coupled family).
CASES = PAPER_CASES + ("hover",)
PROFILES = ("tuned", "paper", "fair")


def _f(unit: str, desc: str, *, check: str | None = None, length: int | None = None,
       choices: Sequence[str] | None = None):
    """Field metadata: unit, description, a range check and the array length (no default:
    every value of the stack's own sections comes from the YAML)."""
    return param(unit, desc, check=check, length=length, choices=choices)


@dataclass(frozen=True)
class ArmParams:
    """Planar 3-link arm in the body x-z plane (x forward, z down).

    Joint angles are measured in the x-z plane from the body x axis toward
    +z (the joint axis is body -y), so a link at angle phi points along
    ``[cos phi, sin phi]``. The DH table of the paper (Table 1: a_i = 0.12 m,
    alpha_i = 0, d_i = 0) gives the links; the base transform (body to joint 1)
    and the tool transform (link 3 to the gripper point), which the paper never
    gives, are ``base_position`` and ``tool_length``.
    """

    link_lengths: tuple = _f("m", "DH link lengths a_i (Table 1)", check="pos", length=3)
    link_masses: tuple = _f("kg", "link masses", check="pos", length=3)
    link_com: tuple = _f("1", "centre of mass along each link, fraction of a_i", check="nonneg", length=3)
    link_inertias: tuple = _f("kg m^2", "link inertia about its centre of mass (axis y)", check="nonneg", length=3)
    base_position: tuple = _f("m", "joint-1 axis in the body frame [x, z]", check="any", length=2)
    tool_length: float = _f("m", "link-3 end to the gripper point, along link 3", check="nonneg")
    gripper_mass: float = _f("kg", "gripper, a point mass at the gripper point", check="nonneg")
    gravity: tuple = _f("m/s^2", "gravity in the body frame [x, z] (z down: +9.81)", check="any", length=2)
    joint_lower: tuple = _f("rad", "lower joint limits (workspace sampling, IK)", check="any", length=3)
    joint_upper: tuple = _f("rad", "upper joint limits", check="any", length=3)
    joint_damping: tuple = _f("N m s/rad", "link-side viscous joint friction", check="nonneg", length=3)


@dataclass(frozen=True)
class TransmissionParams:
    """Cable transmission per joint, Spong flexible-joint form (reflected to the joint)."""

    motor_inertia: tuple = _f("kg m^2", "J_m, motor rotor inertia reflected to the joint", check="pos", length=3)
    motor_damping: tuple = _f("N m s/rad", "D_m, motor-side viscous damping", check="nonneg", length=3)
    cable_stiffness: tuple = _f("N m/rad", "K, cable/joint torsional stiffness", check="pos", length=3)
    cable_damping: tuple = _f("N m s/rad", "D_c, cable internal damping, on theta' - q'", check="nonneg", length=3)
    torque_limit: tuple = _f("N m", "tau_max of the smooth saturation tau_max*tanh(tau/tau_max)", check="pos", length=3)


@dataclass(frozen=True)
class TargetParams:
    """The grasped cylinder: a mass on a spring-damper tether to its anchor.

    The gripper holds it through a stiff spring-damper (the grasp). The contact
    force ``F_e`` is the grasp force the gripper exerts on the cylinder.
    """

    mass: float = _f("kg", "m_e, cylinder mass", check="pos")
    stiffness: float = _f("N/m", "K_e, tether stiffness (isotropic in x-z)", check="nonneg")
    damping: float = _f("N s/m", "B_e, tether damping", check="nonneg")
    grasp_stiffness: float = _f("N/m", "k_g, gripper-cylinder coupling stiffness", check="pos")
    grasp_damping: float = _f("N s/m", "b_g, gripper-cylinder coupling damping", check="nonneg")
    anchor_offset: tuple = _f("m", "tether anchor relative to the gripper's initial position [x, z]", check="any", length=2)


@dataclass(frozen=True)
class DisturbanceParams:
    """Seeded lumped disturbance (Fig. 4): a force at the gripper and the hover perturbation."""

    seed: int = _f("1", "random seed of the realisation (numpy's default_rng takes no negative seed)",
                   check="int_nonneg")
    force_amplitude: tuple = _f("N", "RMS of the disturbance force [x, z]", check="nonneg", length=2)
    base_accel_amplitude: tuple = _f("m/s^2", "RMS of the quadrotor hover acceleration [x, z]", check="nonneg", length=2)
    frequency_min: float = _f("Hz", "lowest component frequency", check="pos")
    frequency_max: float = _f("Hz", "highest component frequency", check="pos")
    components: int = _f("1", "number of sinusoidal components per signal", check="int_pos")


@dataclass(frozen=True)
class SimulationParams:
    dt: float = _f("s", "control period (1 kHz in the paper)", check="pos")
    substeps: int = _f("1", "RK4 sub-steps of the plant per control period", check="int_pos")


@dataclass(frozen=True)
class ImpedanceParams:
    """Desired impedance, eq. (12): M_x (Xdd_d - Xdd) + B_x (Xd_d - Xd) + K_x (X_d - X) = F_e."""

    mass: tuple = _f("kg", "M_x, desired inertia [x, z]", check="pos", length=2)
    damping: tuple = _f("N s/m", "B_x, desired damping [x, z]", check="nonneg", length=2)
    stiffness: tuple = _f("N/m", "K_x, desired stiffness [x, z]", check="pos", length=2)


@dataclass(frozen=True)
class DobParams:
    """Disturbance observer, eqs. (17)-(19)."""

    gain: tuple = _f("1/s", "l, observer gain [x, z]: estimation error obeys e' = -l e", check="pos", length=2)
    form: str = _f("", "auxiliary (acceleration-free) or paper (needs the measured acceleration)",
                   choices=("auxiliary", "paper"))


@dataclass(frozen=True)
class NullspaceParams:
    """Posture task in the null space of J: tau_0 = K_n (q_ref - q) - D_n qdot."""

    stiffness: tuple = _f("N m/rad", "K_n", check="nonneg", length=3)
    damping: tuple = _f("N m s/rad", "D_n", check="nonneg", length=3)


@functools.lru_cache(maxsize=1)
def controller_params_class() -> type:
    """The ``controller`` section: ``algorithm``, one sub-section per registered controller
    (:mod:`uam_control.registry`: the built-ins' in config/uam.yaml, a plugin's with its declared
    defaults), the observer ``dob`` and the null-space task. Built once per process, from the
    registry; importable as ``uam_control.config.ControllerParams`` (pickle finds it there)."""
    specs = registry.controllers()
    fields_ = [("algorithm", str, _f("", "which controller runs", choices=tuple(specs)))]
    for spec in specs.values():
        fields_.append((spec.config_section, spec.params, _f("", spec.summary or spec.label)))
        if spec.name == "fontsm_dob":
            fields_.append(("dob", DobParams, _f("", "disturbance observer (FONTSM-DOB)")))
    if not any(f[0] == "dob" for f in fields_):  # pragma: no cover - the built-ins are always there
        fields_.append(("dob", DobParams, _f("", "disturbance observer")))
    fields_.append(("nullspace", NullspaceParams, _f("", "redundancy resolution")))
    # the shipped files' order: fontsm, fontsm_dob, dob, pd_leso, then plugins, nullspace
    order = {"algorithm": 0, "fontsm": 1, "fontsm_dob": 2, "dob": 3, "pd_leso": 4, "nullspace": 99}
    fields_.sort(key=lambda f: order.get(f[0], 50))
    cls = dataclasses.make_dataclass("ControllerParams", fields_, frozen=True)
    cls.__module__ = __name__
    cls.__qualname__ = "ControllerParams"
    return cls


def __getattr__(name: str):
    if name == "ControllerParams":
        return controller_params_class()
    if name == "CONTROLLERS":
        return registry.names()
    if name == "PAPER_CONTROLLERS":
        # the paper's three (what `uam-case` runs by default), in the registry's order
        from uam_control.metrics import CONTROLLERS as paper
        return tuple(c for c in registry.names() if c in paper)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def plugin_defaults() -> dict:
    """``{'controller': {section: defaults}}`` of the installed plugins (laid under the files)."""
    return {"controller": {s.config_section: s.defaults() for s in registry.controllers().values()
                           if s.defaults()}}


@dataclass(frozen=True)
class CaseParams:
    """One scenario. The arm starts at rest at IK(``start``) (seeded at ``ik_seed``).
    ``kind`` step: the desired point jumps to ``goal`` at t = 0 (Case 1). ``kind`` quintic:
    quintic joint trajectory from IK(``start``) to IK(``goal``) over ``move_time`` (Case 2).
    ``kind`` hold: the desired point stays at ``start`` (hover: station keeping); ``goal`` and
    ``move_time`` are not used."""

    kind: str = _f("", "step, quintic or hold", choices=("step", "quintic", "hold"))
    duration: float = _f("s", "simulated time", check="pos")
    move_time: float = _f("s", "T of the quintic, eq. (36) (unused by a step or a hold)", check="pos")
    start: tuple = _f("m", "initial gripper point [x, z]", check="any", length=2)
    goal: tuple = _f("m", "goal point [x, z] (unused by a hold)", check="any", length=2)
    ik_seed: tuple = _f("rad", "IK seed and null-space rest posture for the start point", check="any", length=3)


@dataclass(frozen=True)
class SensingParams:
    """The sensors between the plant and the robot side: what the controller and the observer
    see. Zero everywhere (the shipped default and the paper's simulation): exact measurements.
    Noise is white and Gaussian, seeded from disturbance.seed (docs/decisions.md §18)."""

    joint_encoder_bits: int = _f("bit", "link-side absolute encoder resolution, 2 pi / 2^bits rad; 0 = exact",
                                 check="int_nonneg")
    joint_encoder_noise: float = _f("rad", "RMS noise on the link angle q, before quantisation", check="nonneg")
    motor_encoder_bits: int = _f("bit", "motor-side encoder resolution (theta, reflected to the joint); 0 = exact",
                                 check="int_nonneg")
    motor_encoder_noise: float = _f("rad", "RMS noise on the motor angle theta", check="nonneg")
    velocity_cutoff: float = _f("Hz", "joint velocities from the measured angles: backward difference through a "
                                "first-order low-pass at this cutoff; 0 = the plant's exact velocities",
                                check="nonneg")
    force_noise: tuple = _f("N", "RMS noise on the measured contact force [x, z]", check="nonneg", length=2)
    force_bias: tuple = _f("N", "standard deviation of a constant force-sensor bias drawn per run [x, z]",
                           check="nonneg", length=2)
    accel_noise: tuple = _f("m/s^2", "RMS noise on the measured gripper acceleration (paper-form observer)",
                            check="nonneg", length=2)
    # The vehicle's own sensors (engine uam: /odometry and /imu, and the world-frame reference's
    # base compensation), from their own stream: switching them on changes no other draw.
    odometry_position_noise: float = _f("m", "RMS noise on each axis of the odometry's position", check="nonneg")
    odometry_attitude_noise: float = _f("rad", "RMS of the odometry's attitude error, a small rotation about "
                                        "each body axis", check="nonneg")
    odometry_velocity_noise: float = _f("m/s", "RMS noise on each axis of the odometry's linear velocity",
                                        check="nonneg")
    odometry_rate_noise: float = _f("rad/s", "RMS noise on each axis of the odometry's body rate", check="nonneg")
    imu_gyro_noise: float = _f("rad/s", "RMS noise on each axis of the IMU's angular velocity", check="nonneg")
    imu_accel_noise: float = _f("m/s^2", "RMS noise on each axis of the IMU's specific force", check="nonneg")

    @property
    def exact(self) -> bool:
        """Whether the arm's sensors report the truth: no noise, bias, quantisation or velocity
        filter (the vehicle's own sensors apart). Then the plant publishes no separate truth."""
        noisy = any(v > 0 for v in (self.joint_encoder_noise, self.motor_encoder_noise, *self.force_noise,
                                    *self.accel_noise, *self.force_bias))
        return not noisy and not self.joint_encoder_bits and not self.motor_encoder_bits \
            and not self.velocity_cutoff > 0


@dataclass(frozen=True)
class ReferenceParams:
    """Where the arm's reference is held (docs/decisions.md §35). ``body``: in the arm's frame B,
    as the paper (the planned gripper path moves with the vehicle). ``world``: in the world
    frame W (B at t = 0), mapped into B at every tick from the vehicle's odometry (the base
    motion compensated); needs the odometry, so only the coupled engine (engine uam). With
    ``compensation_time_constant`` > 0 only the slow part of the base's motion is compensated
    (:class:`uam_control.base_motion.PoseFilter`)."""

    frame: str = _f("", "body (the paper) or world (compensated from /odometry; engine uam only)",
                    choices=("body", "world"))
    compensation_time_constant: float = _f(
        "s", "world frame: the odometry's pose through a first-order low-pass of this time constant "
        "(band-limited compensation: the vehicle's slow drift, not its fast motion); 0 = the pose as it is",
        check="nonneg")


@dataclass(frozen=True)
class ActuationParams:
    """Between the command and the motor torque. Zero: the command acts at once, exactly."""

    delay: int = _f("tick", "transport delay of the torque command, whole control periods", check="int_nonneg")
    torque_constant_error: float = _f("1", "standard deviation of a per-joint relative torque-constant error "
                                      "drawn per run: applied = (1 + e_j) delta(tau_j)", check="nonneg")


@dataclass(frozen=True)
class ModelErrorParams:
    """The plant's true parameters against the nominal ones of the config (which the controller
    and the observer use): each true value is nominal * (1 + e), e uniform in [-a, a], drawn
    per run and parameter. Zero: the plant is the nominal model."""

    inertial: float = _f("1", "a for link masses, link inertias, centres of mass, gripper mass, motor inertias",
                         check="unit_interval")
    compliance: float = _f("1", "a for cable stiffness and damping and the target's tether stiffness",
                           check="unit_interval")
    # One parameter off by a known factor (the benchmark's one-at-a-time sweeps): the true value
    # is nominal * factor, times the random (1 + e) above. All 1: no such error.
    link_mass_factor: float = _f("1", "true link and gripper masses / nominal", check="pos")
    link_inertia_factor: float = _f("1", "true link inertias / nominal", check="pos")
    motor_inertia_factor: float = _f("1", "true motor inertias / nominal", check="pos")
    cable_stiffness_factor: float = _f("1", "true cable stiffnesses / nominal", check="pos")
    cable_damping_factor: float = _f("1", "true cable damping / nominal", check="pos")
    target_stiffness_factor: float = _f("1", "true tether stiffness of the target / nominal", check="pos")
    torque_constant_factor: float = _f("1", "true motor torque constants / nominal (applied = factor (1 + e_j) "
                                       "delta(tau_j))", check="pos")


@dataclass(frozen=True)
class VehicleParams:
    """The quadrotor of the coupled engine (``engine='uam'``, docs/decisions.md §30): a rigid
    body on a free joint, quad X, four rotors with first-order thrust dynamics and limits.
    Frames: world NED-like (x forward, y right, z down, gravity ``arm.gravity`` along +z),
    body FRD with its origin at the vehicle's centre of mass; the arm's frame B (the paper's
    body frame) is fixed to the body at ``arm_mount``, axes parallel to the body's. Defaults:
    PX4's x500 model (PX4-gazebo-models, models/x500_base and x500/model.sdf)."""

    mass: float = _f("kg", "airframe mass without the arm (the arm's link, gripper and motor masses are its own)",
                     check="pos")
    inertia: tuple = _f("kg m^2", "airframe principal inertia about the centre of mass [x, y, z] (body FRD)",
                        check="pos", length=3)
    arm_length: float = _f("m", "rotor distance from the centre of mass (quad X, rotors at +-45 deg)",
                           check="pos")
    thrust_max: float = _f("N", "largest thrust of one rotor", check="pos")
    thrust_min: float = _f("N", "smallest thrust of one rotor (an idling motor)", check="nonneg")
    motor_time_constant: float = _f("s", "first-order lag of a rotor's thrust on its command", check="pos")
    moment_coefficient: float = _f("m", "rotor drag torque per newton of thrust (yaw)", check="nonneg")
    drag_area: tuple = _f("m^2", "C_d A of the airframe along the body axes [x, y, z]: "
                          "F = -rho/2 C_dA |v_r| v_r, v_r = velocity relative to the air", check="nonneg", length=3)
    air_density: float = _f("kg/m^3", "rho of the drag model", check="nonneg")
    arm_mount: tuple = _f("m", "origin of the arm's frame B in the body frame [x, z] (from the centre of mass)",
                          check="any", length=2)


@dataclass(frozen=True)
class FlightControllerParams:
    """The vehicle's autopilot (uam_sim/flight.py): a PX4-style cascade, position P ->
    velocity PID -> thrust vector and attitude setpoint -> attitude P (quaternion error) ->
    body-rate PID -> mixer. Position and velocity run at ``position_rate``, attitude and rate
    at every control period. Gains in acceleration units (m/s^2 per m/s, rad/s^2 per rad/s),
    scaled by the vehicle's mass and inertia, as PX4's are by its hover thrust and torque."""

    mode: str = _f("", "position: hold the initial position and yaw; off: the rotors keep their initial "
                   "thrusts (the free vehicle)", choices=("position", "off"))
    position_rate: float = _f("Hz", "rate of the position and velocity loops (a divisor of 1/dt)", check="pos")
    position_p: tuple = _f("1/s", "position P [horizontal, vertical]", check="nonneg", length=2)
    velocity_p: tuple = _f("1/s", "velocity P [horizontal, vertical]", check="nonneg", length=2)
    velocity_i: tuple = _f("1/s^2", "velocity I [horizontal, vertical]", check="nonneg", length=2)
    velocity_d: tuple = _f("1", "velocity D on the measured velocity [horizontal, vertical]", check="nonneg",
                           length=2)
    velocity_max: tuple = _f("m/s", "velocity setpoint limit [horizontal, vertical]", check="pos", length=2)
    tilt_max: float = _f("rad", "largest tilt of the thrust vector", check=Range(0, 1.5, lo_open=True))
    attitude_p: tuple = _f("1/s", "attitude P [roll, pitch, yaw]", check="nonneg", length=3)
    rate_max: tuple = _f("rad/s", "body-rate setpoint limit [roll, pitch, yaw]", check="pos", length=3)
    rate_p: tuple = _f("1/s", "body-rate P [roll, pitch, yaw]", check="nonneg", length=3)
    rate_i: tuple = _f("1/s^2", "body-rate I [roll, pitch, yaw]", check="nonneg", length=3)
    rate_d: tuple = _f("1", "body-rate D on the measured rate [roll, pitch, yaw]", check="nonneg", length=3)
    rate_integral_limit: tuple = _f("rad/s^2", "bound of each rate integrator's angular acceleration",
                                    check="nonneg", length=3)


@dataclass(frozen=True)
class WindParams:
    """Wind on the airframe of the coupled engine (uam_sim/wind.py): a mean wind plus Dryden
    turbulence, low-altitude forms of MIL-F-8785C / MIL-HDBK-1797, from its own seeded stream;
    applied through the drag model of ``vehicle.drag_area``."""

    mean: tuple = _f("m/s", "mean wind in the world frame [x, y, z] (z down)", check="any", length=3)
    speed_20ft: float = _f("m/s", "W_20, wind speed at 20 ft (6.1 m) that sets the turbulence intensity "
                           "sigma_w = 0.1 W_20; 0 = no turbulence", check="nonneg")
    altitude: float = _f("m", "height above ground for the scale lengths (low-altitude forms: up to 1000 ft)",
                         check=Range(0, 304.8, lo_open=True))
    airspeed_min: float = _f("m/s", "least speed V of the frozen-turbulence (Taylor) time scale L/V, "
                             "used when the mean wind is slower", check="pos")


@dataclass(frozen=True)
class Config:
    arm: ArmParams = _f("", "arm")
    transmission: TransmissionParams = _f("", "transmission")
    target: TargetParams = _f("", "contact target")
    disturbance: DisturbanceParams = _f("", "disturbance")
    simulation: SimulationParams = _f("", "simulation")
    impedance: ImpedanceParams = _f("", "impedance")
    controller: ControllerParams = _f("", "controller")
    reference: ReferenceParams = _f("", "the frame the reference is held in")
    sensing: SensingParams = _f("", "sensors (what the robot side measures)")
    actuation: ActuationParams = _f("", "command delay and torque-constant error")
    model_error: ModelErrorParams = _f("", "the plant's true parameters against the nominal ones")
    vehicle: VehicleParams = _f("", "the quadrotor of the coupled engine (engine uam)")
    flight_controller: FlightControllerParams = _f("", "the vehicle's autopilot (engine uam)")
    wind: WindParams = _f("", "wind and turbulence on the airframe (engine uam)")
    case1: CaseParams = _f("", "Case 1, step")
    case2: CaseParams = _f("", "Case 2, harmonic (quintic) trajectory")
    hover: CaseParams = _f("", "hover: the arm holds its start point (station keeping; not the paper's)")
    case: str = _f("", "the case a node runs", choices=CASES)

    def case_params(self, name: str | None = None) -> CaseParams:
        name = name or self.case
        if name not in CASES:
            raise ConfigError(f"case = {name!r}: must be one of {', '.join(CASES)}")
        return getattr(self, name)

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Config":
        """A new validated Config with dotted keys replaced, e.g. {'controller.algorithm': 'fontsm'}."""
        tree = to_dict(self)
        for key, value in overrides.items():
            _set_dotted(tree, key, value)
        return from_dict(tree)


# ----------------------------------------------------------------------------- building

def _is_dc(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _resolve_type(cls, f):
    tp = f.type
    if tp == "ControllerParams":
        return controller_params_class()
    if isinstance(tp, str):
        tp = {"tuple": tuple, "float": float, "int": int, "str": str}.get(tp) or globals()[tp]
    return tp


def _number(name: str, v: Any, integer: bool) -> float | int:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{name} = {v!r}: must be a number")
    if not math.isfinite(v):
        raise ConfigError(f"{name} = {v!r}: must be finite")
    if integer:
        if float(v) != int(v):
            raise ConfigError(f"{name} = {v!r}: must be an integer")
        return int(v)
    return float(v)


def _check(name: str, v: float, check) -> None:
    rng = resolve_check(check)
    if rng is not None and not rng(v):
        raise ConfigError(f"{name} = {v!r}: must be {check_text(check)}")


def _build(cls, data: Any, prefix: str):
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or 'configuration'}: expected a mapping of parameters, got {data!r}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        where = f"{prefix}." if prefix else ""
        raise ConfigError(f"unknown parameter {where}{unknown[0]} (known here: {', '.join(sorted(known))})")
    kw = {}
    for f in fields(cls):
        name = f"{prefix}.{f.name}" if prefix else f.name
        if f.name not in data:
            raise ConfigError(f"missing parameter {name} ({f.metadata['desc']})")
        v = data[f.name]
        tp = _resolve_type(cls, f)
        md = f.metadata
        if _is_dc(tp):
            kw[f.name] = _build(tp, v, name)
        elif md["choices"]:
            if v not in md["choices"]:
                raise ConfigError(f"{name} = {v!r}: must be one of {', '.join(md['choices'])}")
            kw[f.name] = v
        elif tp is tuple:
            if isinstance(v, (str, bytes)) or not isinstance(v, Sequence):
                raise ConfigError(f"{name} = {v!r}: must be a list of {md['length']} numbers")
            if md["length"] is not None and len(v) != md["length"]:
                raise ConfigError(f"{name} = {list(v)!r}: must have {md['length']} elements, got {len(v)}")
            vals = tuple(_number(name, x, False) for x in v)
            for x in vals:
                _check(name, x, md["check"])
            kw[f.name] = vals
        elif tp is int:
            x = _number(name, v, True)
            _check(name, x, md["check"])
            kw[f.name] = x
        elif tp is float:
            x = _number(name, v, False)
            _check(name, x, md["check"])
            kw[f.name] = x
        elif tp is str:
            if not isinstance(v, str):
                raise ConfigError(f"{name} = {v!r}: must be a string")
            kw[f.name] = v
        else:  # pragma: no cover - programming error
            raise TypeError(f"unsupported field type {tp} for {name}")
    obj = cls(**kw)
    _cross_checks(obj, prefix)
    return obj


def _cross_checks(obj, prefix: str) -> None:
    if isinstance(obj, DisturbanceParams) and obj.frequency_max < obj.frequency_min:
        raise ConfigError(f"{prefix}.frequency_max = {obj.frequency_max}: must be >= "
                          f"{prefix}.frequency_min = {obj.frequency_min}")
    if isinstance(obj, VehicleParams) and not obj.thrust_min < obj.thrust_max:
        raise ConfigError(f"{prefix}.thrust_max = {obj.thrust_max}: must be > {prefix}.thrust_min = {obj.thrust_min}")
    if isinstance(obj, ArmParams):
        for i, (lo, hi) in enumerate(zip(obj.joint_lower, obj.joint_upper)):
            if not lo < hi:
                raise ConfigError(f"{prefix}.joint_upper[{i}] = {hi}: must be > {prefix}.joint_lower[{i}] = {lo}")


def from_dict(tree: Mapping[str, Any]) -> Config:
    """Validate a nested mapping (the contents of ``ros__parameters``) into a Config."""
    return _build(Config, tree, "")


def to_dict(obj) -> dict:
    """The nested-dict form of a Config (or any part), lists for arrays."""
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{'a': {'b': 1}} -> {'a.b': 1}``: the names ROS 2 gives nested params-file keys."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for k, v in flat.items():
        _set_dotted(tree, k, v)
    return tree


def _set_dotted(tree: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = tree
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"cannot set {key}: {p} is not a group")
        node = nxt
    node[parts[-1]] = value


def _deep_merge(base: dict, over: Mapping) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


# ----------------------------------------------------------------------------- files

def config_dir() -> Path:
    """The directory of the shipped YAML files: the source tree's ``config/`` or, when
    installed, ``share/uam_impedance/config`` (found through the ament index or sys.prefix)."""
    env = os.environ.get("UAM_CONFIG_DIR")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent.parent / "config"
    if (here / "uam.yaml").is_file():
        return here
    # the prefix this package is installed in (.../lib/python3.X/site-packages/uam_control), then
    # the running interpreter's (a venv that sees the package through a .pth file)
    parents = Path(__file__).resolve().parents
    for prefix in ((parents[4],) if len(parents) > 4 else ()) + (Path(sys.prefix),):
        cand = prefix / "share" / "uam_impedance" / "config"
        if (cand / "uam.yaml").is_file():
            return cand
    try:  # a colcon install
        from ament_index_python.packages import get_package_share_directory
        cand = Path(get_package_share_directory("uam_impedance")) / "config"
        if (cand / "uam.yaml").is_file():
            return cand
    except Exception:  # noqa: BLE001 - any failure means "not found"
        pass
    raise ConfigError("cannot find the shipped config/uam.yaml (set UAM_CONFIG_DIR)")


def read_params_file(path: str | os.PathLike) -> dict[str, dict]:
    """Read a ROS 2 params file into {node_name: parameters}. Fails with a ConfigError on a
    missing or malformed file. A file unchanged since it was last read (same size and
    modification time) is not parsed again: a study loads the same files thousands of times."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    st = p.stat()
    return copy.deepcopy(_read_params_file(str(p.resolve()), st.st_mtime_ns, st.st_size))


@functools.lru_cache(maxsize=64)
def _read_params_file(path: str, mtime_ns: int, size: int) -> dict[str, dict]:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {str(p)!r} is not valid YAML: {exc}".splitlines()[0]) from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"config file {str(p)!r}: top level must map node names to "
                          "'ros__parameters' (ROS 2 params-file form)")
    out = {}
    for node, body in data.items():
        if not isinstance(body, Mapping) or "ros__parameters" not in body:
            raise ConfigError(f"config file {str(p)!r}: section {node!r} has no 'ros__parameters' "
                              "(ROS 2 params-file form: <node>: {ros__parameters: {...}})")
        params = body["ros__parameters"]
        if not isinstance(params, Mapping):
            raise ConfigError(f"config file {str(p)!r}: {node}.ros__parameters must be a mapping")
        out[str(node)] = dict(params)
    return out


def profile_path(profile: str) -> Path:
    """The file of a gain profile: a shipped name (``PROFILES``) or the path of a params
    file (``.yaml``/``.yml``, e.g. one written by ``uam-study``'s tuning)."""
    if profile in PROFILES:
        return config_dir() / f"profile_{profile}.yaml"
    p = Path(str(profile))
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p.resolve()
    raise ConfigError(f"profile = {profile!r}: must be one of {', '.join(PROFILES)} "
                      "or an existing .yaml params file")


def default_files(profile: str = "tuned") -> list[Path]:
    return [config_dir() / "uam.yaml", profile_path(profile)]


def load_config(*paths: str | os.PathLike, profile: str | None = "tuned", node: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> Config:
    """Load the shipped defaults, a gain profile, then each file in ``paths`` (later wins).

    Parameters under ``/**`` apply to every node; those under ``node`` (when given) are laid
    over them, as ROS 2 does for a params file.
    """
    files = [config_dir() / "uam.yaml"]
    if profile is not None:
        files.append(profile_path(profile))
    files.extend(Path(p) for p in paths)
    tree: dict = plugin_defaults()
    for fpath in files:
        sections = read_params_file(fpath)
        for sect in ("/**", node):
            if sect and sect in sections:
                tree = _deep_merge(tree, unflatten(flatten(sections[sect])))
    if overrides:
        for k, v in overrides.items():
            _set_dotted(tree, k, v)
    return from_dict(tree)


def describe_parameters() -> list[tuple[str, str, str]]:
    """(dotted name, unit, description) for every parameter, for docs and node declarations."""
    rows = []

    def walk(cls, prefix):
        for f in fields(cls):
            tp = _resolve_type(cls, f)
            name = f"{prefix}.{f.name}" if prefix else f.name
            if _is_dc(tp):
                walk(tp, name)
            else:
                rows.append((name, f.metadata["unit"], f.metadata["desc"]))
    walk(Config, "")
    return rows


if __name__ == "__main__":  # pragma: no cover - validation helper
    import argparse
    import sys

    ap = argparse.ArgumentParser(description="Validate config files (docs/parameters.md: "
                                             "python -m uam_control.tools.paramdoc).")
    ap.add_argument("files", nargs="*", help="params files laid over the defaults")
    ap.add_argument("--profile", default="tuned", choices=PROFILES)
    a = ap.parse_args()
    try:
        load_config(*a.files, profile=a.profile)
    except ConfigError as exc:
        print(f"config: {exc}", file=sys.stderr)
        raise SystemExit(2)
    print("configuration OK")


def n_ticks(cfg: "Config", case: str, duration: float | None = None) -> int:
    """Number of samples of a run of ``case``: ticks 0..round(duration/dt), inclusive
    (``duration`` defaults to the case's)."""
    T = cfg.case_params(case).duration if duration is None else duration
    return int(round(T / cfg.simulation.dt)) + 1
