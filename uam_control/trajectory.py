"""Reference trajectories of the two cases (paper section 4).

* :class:`QuinticTrajectory`: the fifth-degree joint polynomial of eq. (36), one per joint,
  fixed by position, velocity and acceleration at t = 0 and t = T.
* :class:`CartesianPlan` (built by :func:`plan_case`): the desired gripper motion
  ``X_d, Xd_d, Xdd_d`` (2,) and the joint reference ``q_d, qd_d, qdd_d`` (3,) of a case:
  Case 2 (``kind: quintic``) is IK of start and goal (eqs. 4-9) joined by the quintic, mapped
  to the task space through the kinematics; Case 1 (``kind: step``) is a step to the goal at
  t = 0.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields

import numpy as np

from uam_control.arm import ArmModel, FastArm
from uam_control.config import n_ticks  # noqa: F401 - re-exported (it needs no kernel)

from uam_control.kernels import task_motion
from uam_control.kinematics import UnreachableTargetError, solve_ik

__all__ = ["QuinticTrajectory", "PlanSample", "CartesianPlan", "plan_case", "case_plan", "n_ticks"]


def _vec(name: str, v, n: int | None) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(v, dtype=float))
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a scalar or a 1-D vector, got shape {arr.shape}")
    if n is not None:
        if arr.size == 1 and n != 1:
            arr = np.full(n, float(arr[0]))
        elif arr.size != n:
            raise ValueError(f"{name} has {arr.size} elements, expected {n} (the length of q0)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {arr.tolist()} must be finite (no NaN or Inf)")
    return arr


class QuinticTrajectory:
    """Fifth-degree polynomial per joint, eq. (36)::

        q(t) = a0 + a1 t + a2 t^2 + a3 t^3 + a4 t^4 + a5 t^5,   0 <= t <= T

    with q(0) = q0, q'(0) = v0, q''(0) = a0, q(T) = qT, q'(T) = vT, q''(T) = aT.

    Parameters
    ----------
    q0, qT : array_like (n,)
        Start and end positions (any dimension n >= 1; a scalar is a 1-vector).
    T : float
        Duration (s), > 0.
    v0, vT, a0, aT : array_like (n,) or scalar
        Boundary velocities and accelerations (a scalar applies to every joint). Default 0:
        rest to rest, for which ``q(t) = q0 + (qT - q0)(10 s^3 - 15 s^4 + 6 s^5)``, s = t/T.

    Outside [0, T] the trajectory is held: for t < 0 :meth:`sample` returns the start state
    (q0, v0, a0), for t > T the end state (qT, vT, aT). With the default zero boundary rates
    both are a rest; with nonzero vT or aT the held end state is the prescribed boundary value
    (not an extrapolation, and not consistent as a motion: q stays at qT).
    """

    def __init__(self, q0, qT, T, v0=0.0, vT=0.0, a0=0.0, aT=0.0):
        if isinstance(T, bool) or not isinstance(T, (int, float, np.floating, np.integer)) \
                or not math.isfinite(float(T)) or not float(T) > 0:
            raise ValueError(f"T = {T!r}: the duration must be a finite number > 0")
        self.T = float(T)
        self.q0 = _vec("q0", q0, None)
        n = self.q0.size
        self.qT = _vec("qT", qT, n)
        if self.qT.size != n:  # pragma: no cover - _vec raises already
            raise ValueError("qT and q0 differ in length")
        self.v0 = _vec("v0", v0, n)
        self.vT = _vec("vT", vT, n)
        self.a0 = _vec("a0", a0, n)
        self.aT = _vec("aT", aT, n)
        self.n = n
        T1 = self.T
        h = self.qT - self.q0
        # closed-form solution of the six boundary conditions
        c0 = self.q0
        c1 = self.v0
        c2 = 0.5 * self.a0
        c3 = (20.0 * h - (8.0 * self.vT + 12.0 * self.v0) * T1
              - (3.0 * self.a0 - self.aT) * T1 ** 2) / (2.0 * T1 ** 3)
        c4 = (-30.0 * h + (14.0 * self.vT + 16.0 * self.v0) * T1
              + (3.0 * self.a0 - 2.0 * self.aT) * T1 ** 2) / (2.0 * T1 ** 4)
        c5 = (12.0 * h - 6.0 * (self.vT + self.v0) * T1
              + (self.aT - self.a0) * T1 ** 2) / (2.0 * T1 ** 5)
        self._c = np.vstack([c0, c1, c2, c3, c4, c5])
        self._c.setflags(write=False)

    @property
    def coefficients(self) -> np.ndarray:
        """(6, n): row k holds a_k of eq. (36) for every joint (read-only)."""
        return self._c

    def sample(self, t):
        """Position, velocity and acceleration at time(s) ``t`` (s).

        Parameters
        ----------
        t : float or array_like
            A scalar gives arrays of shape (n,); an array of shape S gives shape S + (n,),
            i.e. (len(t), n) for a 1-D array. Held outside [0, T] (see the class docstring).

        Returns
        -------
        q, qd, qdd : ndarray
        """
        t_arr = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t_arr)):
            raise ValueError("t must be finite (no NaN or Inf)")
        tc = np.clip(t_arr, 0.0, self.T)[..., None]  # shape S + (1,)
        c = self._c
        q = c[0] + tc * (c[1] + tc * (c[2] + tc * (c[3] + tc * (c[4] + tc * c[5]))))
        qd = c[1] + tc * (2 * c[2] + tc * (3 * c[3] + tc * (4 * c[4] + tc * 5 * c[5])))
        qdd = 2 * c[2] + tc * (6 * c[3] + tc * (12 * c[4] + tc * 20 * c[5]))
        before = (t_arr < 0.0)[..., None]
        after = (t_arr > self.T)[..., None]
        # exact boundary values outside [0, T] (no rounding from the polynomial)
        q = np.where(before, self.q0, np.where(after, self.qT, q))
        qd = np.where(before, self.v0, np.where(after, self.vT, qd))
        qdd = np.where(before, self.a0, np.where(after, self.aT, qdd))
        return q, qd, qdd

    def __repr__(self) -> str:
        return f"QuinticTrajectory(q0={self.q0.tolist()}, qT={self.qT.tolist()}, T={self.T})"


@dataclass(frozen=True)
class PlanSample:
    """The reference at one time (1-D fields) or on a time grid (fields with a leading axis).

    ``t`` (s), ``X_d``, ``Xd_d``, ``Xdd_d`` (2,) desired gripper point [x, z] (m, m/s, m/s^2),
    ``q_d``, ``qd_d``, ``qdd_d`` (3,) joint reference (rad, rad/s, rad/s^2). Also readable as a
    mapping: ``s['X_d']``, ``s.as_dict()``.
    """

    t: np.ndarray
    X_d: np.ndarray
    Xd_d: np.ndarray
    Xdd_d: np.ndarray
    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    @staticmethod
    def keys():
        return tuple(f.name for f in fields(PlanSample))

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.keys()}


class CartesianPlan:
    """Desired gripper and joint motion of one case (use :func:`plan_case` to build it).

    Parameters
    ----------
    model : uam_control.arm.ArmModel
    kind : {'quintic', 'step', 'hold'}
    q_start : array_like (3,)
        Initial joint angles of the plant (IK of the case's start point).
    q_goal : array_like (3,)
        Joint angles at the goal (IK of the goal point, seeded from ``q_start``).
    duration : float
        Simulated time (s).
    move_time : float
        T of the quintic (s); ignored by a step.
    goal : array_like (2,), optional
        The goal point of a step (default ``fk(q_goal)``).

    Attributes
    ----------
    kind, duration, move_time, q_start, q_goal, X_start, X_goal, joint_trajectory
        ``joint_trajectory`` is the :class:`QuinticTrajectory` (None for a step).

    Notes
    -----
    quintic: ``q_d(t)`` is the rest-to-rest quintic from q_start to q_goal over move_time (held
    at q_goal after it), and the task reference is its exact image through the kinematics:
    ``X_d = fk(q_d)``, ``Xd_d = J q_d'``, ``Xdd_d = J q_d'' + Jdot q_d'``.

    step: the desired point is the goal from t = 0 on, with zero velocity and acceleration; the
    joint reference (the null-space posture reference) is q_goal, constant. The plant still
    starts at q_start.

    hold: a step that stays where it starts (q_goal = q_start, X_goal = fk(q_start)).
    """

    KINDS = ("quintic", "step", "hold")

    def __init__(self, model, kind, q_start, q_goal, duration, move_time=None, goal=None):
        if kind not in self.KINDS:
            raise ValueError(f"kind = {kind!r}: must be one of {', '.join(self.KINDS)}")
        if not (isinstance(duration, (int, float, np.floating, np.integer)) and math.isfinite(duration)
                and duration > 0):
            raise ValueError(f"duration = {duration!r}: must be a finite number > 0")
        self.model = model
        self._fast = FastArm(model)
        self.kind = kind
        self.duration = float(duration)
        self.q_start = _vec("q_start", q_start, 3)
        self.q_goal = _vec("q_goal", q_goal, 3)
        self.X_start = np.asarray(model.fk(self.q_start), dtype=float)
        self.X_goal = (np.asarray(model.fk(self.q_goal), dtype=float) if goal is None
                       else _vec("goal", goal, 2))
        if kind == "quintic":
            if move_time is None:
                raise ValueError("a quintic plan needs move_time")
            self.move_time = float(move_time)
            self.joint_trajectory = QuinticTrajectory(self.q_start, self.q_goal, self.move_time)
        else:
            self.move_time = None if move_time is None else float(move_time)
            self.joint_trajectory = None

    @property
    def still_after(self) -> float:
        """The time (s) after which the reference is the goal at rest, the same numbers bit
        for bit at every later time: the quintic's move_time; 0 for a step or a hold."""
        return self.move_time if self.kind == "quintic" else 0.0

    def _evaluate(self, t: np.ndarray) -> PlanSample:
        """t: 1-D array of times -> PlanSample with a leading time axis."""
        K = t.size
        if self.kind in ("step", "hold"):
            return PlanSample(
                t=t.copy(),
                X_d=np.tile(self.X_goal, (K, 1)), Xd_d=np.zeros((K, 2)), Xdd_d=np.zeros((K, 2)),
                q_d=np.tile(self.q_goal, (K, 1)), qd_d=np.zeros((K, 3)), qdd_d=np.zeros((K, 3)))
        q, qd, qdd = (np.ascontiguousarray(a) for a in self.joint_trajectory.sample(t))
        X = np.empty((K, 2))
        Xd = np.empty((K, 2))
        Xdd = np.empty((K, 2))
        # the gripper point's X, J qd and J qdd + Jdot qd, compiled (uam_control.kernels)
        task_motion(self._fast.vector, q, qd, qdd, X, Xd, Xdd)
        return PlanSample(t=t.copy(), X_d=X, Xd_d=Xd, Xdd_d=Xdd, q_d=q, qd_d=qd, qdd_d=qdd)

    def sample(self, t) -> PlanSample:
        """The reference at time ``t`` (s): a scalar gives (2,) and (3,) fields, a 1-D array of
        times gives (len(t), 2) and (len(t), 3). Held at the goal after move_time and after
        ``duration``; before t = 0 it is the start state (quintic) or the goal (step)."""
        t_arr = np.asarray(t, dtype=float)
        if t_arr.ndim > 1:
            raise ValueError(f"t must be a scalar or a 1-D array, got shape {t_arr.shape}")
        if not np.all(np.isfinite(t_arr)):
            raise ValueError("t must be finite (no NaN or Inf)")
        s = self._evaluate(np.atleast_1d(t_arr))
        if t_arr.ndim == 0:
            return PlanSample(**{k: v[0] for k, v in s.as_dict().items()})
        return s

    def sample_grid(self, dt: float, duration: float | None = None) -> PlanSample:
        """The reference at every tick ``t_k = k dt``, ``k = 0 .. round(duration / dt)``
        (both ends included), ``duration`` defaulting to the plan's. Fields have a leading
        axis of length ``round(duration / dt) + 1``."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r}: must be a finite number > 0")
        duration = self.duration if duration is None else float(duration)
        if not (math.isfinite(duration) and duration >= 0):
            raise ValueError(f"duration = {duration!r}: must be a finite number >= 0")
        K = int(round(duration / dt)) + 1
        return self._evaluate(np.arange(K) * float(dt))

    def __repr__(self) -> str:
        return (f"CartesianPlan(kind={self.kind!r}, duration={self.duration}, "
                f"q_start={self.q_start.round(4).tolist()}, q_goal={self.q_goal.round(4).tolist()})")


def plan_case(model, case_params, name: str | None = None) -> CartesianPlan:
    """Build the plan of one case from its :class:`uam_control.config.CaseParams`.

    Both kinds: ``q_start = solve_ik(model, start, ik_seed)`` (the plant's initial joint
    angles, rest posture = ik_seed) and ``q_goal = solve_ik(model, goal, q_start)`` (seeded and
    rested at q_start, so the arm stays on the same branch and moves little in the null space).
    ``quintic``: the rest-to-rest quintic of eq. (36) from q_start to q_goal over ``move_time``;
    both ends lie within the joint limits and the rest-to-rest profile moves monotonically
    between them, so the whole joint path does. ``step``: the goal point from t = 0.
    ``hold``: no goal (its ``goal`` is not solved): the start point throughout.

    Raises
    ------
    UnreachableTargetError
        The start or goal point cannot be reached (see :func:`solve_ik`); with ``name``
        (the case, e.g. ``'case2'``) the message begins with the parameter and its value,
        ``case2.goal = [1.5, 0.0]: ...``.
    """
    def solve(what, target, seed):
        try:
            return solve_ik(model, target, seed)
        except UnreachableTargetError as exc:
            if name is None:
                raise
            raise UnreachableTargetError(
                f"{name}.{what} = {[float(x) for x in target]!r}: {exc}") from None

    q_start = solve("start", case_params.start, case_params.ik_seed)
    if case_params.kind == "hold":
        return CartesianPlan(model, "hold", q_start, q_start, case_params.duration,
                             move_time=case_params.move_time)
    q_goal = solve("goal", case_params.goal, q_start)
    goal = None if case_params.kind == "quintic" else case_params.goal
    return CartesianPlan(model, case_params.kind, q_start, q_goal, case_params.duration,
                         move_time=case_params.move_time, goal=goal)


@functools.lru_cache(maxsize=16)
def case_plan(cfg, case: str | None = None) -> CartesianPlan:
    """The plan of ``case`` (default ``cfg.case``) under ``cfg``: the one place a case is set
    up (its start posture is the plant's initial state). The simulation, the plant and planner
    nodes and the launcher all call it; a Config is immutable, so the plan is computed once
    per configuration and case in a process (treat the returned plan as read-only).

    Raises ConfigError (an unknown case) or UnreachableTargetError, as :func:`plan_case`.
    """
    name = case or cfg.case
    return plan_case(ArmModel(cfg.arm), cfg.case_params(name), name=name)
