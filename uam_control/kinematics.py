"""Inverse kinematics and the Monte Carlo workspace of the planar 3-link arm.

Paper section 2.1, eqs. (4)-(9): the arm is redundant in the x-z task (J is 2 x 3), so the
inverse solution is taken with the right pseudo-inverse ``J^+ = J^T (J J^T)^-1`` plus a
null-space term ``(I - J^+ J) P``. Section 4, eq. (35): the workspace by Monte Carlo sampling
of the joint angles.

Everything here works on a :class:`uam_control.arm.ArmModel` (``fk``, ``jacobian``, ``base``,
``reach``, ``q_lower``, ``q_upper``) in SI units: positions [x, z] in m in the body frame
(x forward, z down), joint angles in rad.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = [
    "UnreachableTargetError",
    "inner_radius",
    "solve_ik",
    "solve_ik_info",
    "IKResult",
    "workspace_monte_carlo",
]

# Largest joint step per iteration (rad, infinity norm): keeps a Newton step from a poor seed
# from jumping to another branch of the solution set.
_MAX_STEP = 0.5
# Joint limits are checked with this slack (rad): a solution exactly on a limit converges to
# it only up to the null-space tolerance.
_LIMIT_TOL = 1e-8
# Backtracking on |e|: at most this many halvings of the step.
_MAX_HALVINGS = 30


class UnreachableTargetError(ValueError):
    """The requested gripper point cannot be reached by the arm.

    Raised when the target lies outside the reach annulus around joint 1, when the
    iteration does not converge, or when the converged joint angles violate the joint limits.
    The message says which, with the numbers.
    """


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in np.asarray(v, dtype=float)) + "]"


def _effective_lengths(model) -> np.ndarray:
    """Lengths of the three segments from joint to joint and joint 3 to the gripper point.

    The tool lies along link 3 (see :mod:`uam_control.arm`), so the last segment is a3 + tool.
    """
    a = np.asarray(model.a, dtype=float).copy()
    a[-1] += float(model.tool)
    return a


def inner_radius(model) -> float:
    """Smallest distance of the gripper point from joint 1 with unlimited joint rotation.

    For a planar serial chain of segment lengths L_i the reachable distances form the annulus
    ``[max(0, 2 max L_i - sum L_i), sum L_i]``: the point can fold back onto joint 1 unless one
    segment is longer than all the others together. Joint limits may shrink it further; that
    is caught after the iteration.
    """
    L = _effective_lengths(model)
    return float(max(0.0, 2.0 * L.max() - L.sum()))


def _as_finite_vector(name: str, v, length: int) -> np.ndarray:
    arr = np.asarray(v, dtype=float)
    if arr.shape != (length,):
        raise ValueError(f"{name} must have shape ({length},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {_fmt(arr)} must be finite (no NaN or Inf)")
    return arr


def _pinv(J: np.ndarray, damping: float) -> np.ndarray:
    """Right pseudo-inverse ``J^T (J J^T + damping^2 I)^-1`` (eq. 8 for damping = 0).

    Falls back to the SVD pseudo-inverse when ``J J^T`` is singular (the arm stretched out or
    folded), where the closed form does not exist.
    """
    JJt = J @ J.T
    if damping > 0.0:
        JJt = JJt + damping ** 2 * np.eye(J.shape[0])
    if np.linalg.cond(JJt) < 1e12:
        return J.T @ np.linalg.inv(JJt)
    return np.linalg.pinv(J, rcond=1e-12)


def _wrap_into_limits(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Each angle's representative modulo 2 pi nearest the middle of its joint range."""
    mid = 0.5 * (lo + hi)
    return q - 2.0 * np.pi * np.round((q - mid) / (2.0 * np.pi))


class IKResult:
    """Solution of :func:`solve_ik_info`.

    Attributes
    ----------
    q : ndarray (3,)
        Joint angles (rad).
    iterations : int
        Iterations performed (task convergence plus null-space settling).
    task_iterations : int
        Iterations after which ``|e| <= tol`` first held.
    residual : float
        Final ``|target - fk(q)|`` (m).
    nullspace_settled : bool
        The null-space pull reached its own tolerance before ``max_iter``.
    """

    __slots__ = ("q", "iterations", "task_iterations", "residual", "nullspace_settled")

    def __init__(self, q, iterations, task_iterations, residual, nullspace_settled):
        self.q = q
        self.iterations = iterations
        self.task_iterations = task_iterations
        self.residual = residual
        self.nullspace_settled = nullspace_settled

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return (f"IKResult(q={_fmt(self.q)}, iterations={self.iterations}, "
                f"task_iterations={self.task_iterations}, residual={self.residual:.3e}, "
                f"nullspace_settled={self.nullspace_settled})")


def solve_ik_info(model, target, q_seed, *, q_rest=None, tol: float = 1e-10, max_iter: int = 200,
                  nullspace_gain: float = 0.5, damping: float = 0.0) -> IKResult:
    """:func:`solve_ik`, returning the iteration count and residual as well (an :class:`IKResult`)."""
    target = _as_finite_vector("target", target, 2)
    q = _as_finite_vector("q_seed", q_seed, 3).copy()
    q_rest = q.copy() if q_rest is None else _as_finite_vector("q_rest", q_rest, 3)
    for name, val in (("tol", tol), ("nullspace_gain", nullspace_gain), ("damping", damping)):
        if not math.isfinite(val):
            raise ValueError(f"{name} = {val!r} must be finite")
    if not tol > 0:
        raise ValueError(f"tol = {tol!r} must be > 0")
    if nullspace_gain < 0:
        raise ValueError(f"nullspace_gain = {nullspace_gain!r} must be >= 0")
    if damping < 0:
        raise ValueError(f"damping = {damping!r} must be >= 0")
    if isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1:
        raise ValueError(f"max_iter = {max_iter!r} must be an integer >= 1")
    max_iter = int(max_iter)

    # --- reach annulus around joint 1 --------------------------------------------------
    base = np.asarray(model.base, dtype=float)
    reach = float(model.reach)
    r_in = inner_radius(model)
    dist = float(np.linalg.norm(target - base))
    slack = 1e-12 * reach
    if dist > reach + slack:
        raise UnreachableTargetError(
            f"target {_fmt(target)} m is {dist:.4f} m from joint 1 at {_fmt(base)} m, beyond the "
            f"arm's reach of {reach:.4f} m (reachable distances: {r_in:.4f} to {reach:.4f} m)")
    if dist < r_in - slack:
        raise UnreachableTargetError(
            f"target {_fmt(target)} m is {dist:.4f} m from joint 1 at {_fmt(base)} m, inside the "
            f"arm's inner radius of {r_in:.4f} m (reachable distances: {r_in:.4f} to {reach:.4f} m)")

    # --- Newton iteration on eq. (8)-(9) with a null-space pull toward q_rest ----------
    # Null-space convergence: stop once the pull would move the gripper-scale lengths by less
    # than tol (|dq_null| * reach <= tol); the task residual alone decides success.
    null_tol = tol / max(reach, 1e-12)
    accept_floor = 1e-4 * reach  # a step may raise |e| up to this (null-space curvature)
    I3 = np.eye(3)
    e = target - model.fk(q)
    err = float(np.linalg.norm(e))
    it = 0
    task_it = None
    settled = False
    correcting = False
    gain = float(nullspace_gain)
    best = (q.copy(), err) if err <= tol else None
    while True:
        if task_it is None and err <= tol:
            task_it = it
        J = model.jacobian(q)
        Jp0 = _pinv(J, 0.0)
        Jp = Jp0 if damping == 0.0 else _pinv(J, damping)
        dq_task = Jp @ e
        # the projector uses the undamped pseudo-inverse: exact, J N = 0, so the null-space pull
        # cannot bias the task solution even with damping > 0
        pull = (I3 - Jp0 @ J) @ (q_rest - q)
        dq_null = gain * pull
        if err <= tol and nullspace_gain * float(np.linalg.norm(pull)) <= null_tol:
            settled = True
            break
        if it >= max_iter:
            break
        # eq. (8): task step plus null-space pull. After a step whose null-space part raised
        # |e| (the self-motion manifold curves away from the linear step, strongly near the
        # workspace boundary) the following steps are pure task corrections until |e| <= tol:
        # a predictor-corrector that stops the pull from holding |e| at the acceptance floor.
        with_null = not correcting
        dq = dq_task + dq_null if with_null else dq_task
        big = float(np.max(np.abs(dq)))
        if big > _MAX_STEP:
            dq *= _MAX_STEP / big
        # backtracking on |e|: accept a sufficient decrease or, for a step with the null-space
        # pull, an error still small enough for the corrector
        floor = accept_floor if with_null else 0.0
        alpha = 1.0
        for _ in range(_MAX_HALVINGS):
            q_new = q + alpha * dq
            e_new = target - model.fk(q_new)
            err_new = float(np.linalg.norm(e_new))
            if err_new <= max((1.0 - 1e-4 * alpha) * err, floor):
                break
            alpha *= 0.5
        if with_null and err_new > max(err, tol):
            correcting = True
            if alpha < 1.0:
                # the full null-space step overshot the curved self-motion manifold: halve the
                # pull from now on (its fixed point N (q_rest - q) = 0, the answer, is unchanged)
                gain *= 0.5
        elif err_new <= tol:
            correcting = False
        q, e, err = q_new, e_new, err_new
        it += 1
        if err <= tol:
            best = (q.copy(), err)

    if not err <= tol and best is not None:
        # the null-space pull had not settled at max_iter: return the last task solution
        q, err = best
    if not err <= tol:
        raise UnreachableTargetError(
            f"inverse kinematics for target {_fmt(target)} m (from seed {_fmt(q_seed)} rad) did not "
            f"converge within max_iter = {max_iter} iterations to tol = {tol:.1e} m: residual "
            f"|target - fk(q)| = {err:.3e} m at q = {_fmt(q)} rad (the target may be outside the "
            f"workspace allowed by the joint limits, or the seed too far from a solution)")

    q = _wrap_into_limits(q, model.q_lower, model.q_upper)
    lim_tol = _LIMIT_TOL
    for i in range(3):
        lo, hi = float(model.q_lower[i]), float(model.q_upper[i])
        if q[i] < lo - lim_tol or q[i] > hi + lim_tol:
            raise UnreachableTargetError(
                f"inverse kinematics for target {_fmt(target)} m converged to q = {_fmt(q)} rad, "
                f"but joint {i + 1} = {q[i]:.4f} rad is outside its limits [{lo:.4f}, {hi:.4f}] rad "
                f"(try another seed q_seed or rest posture q_rest, or the target is not reachable "
                f"within the joint limits)")
    return IKResult(q, it, it if task_it is None else task_it, err, settled)


def solve_ik(model, target, q_seed, *, q_rest=None, tol: float = 1e-10, max_iter: int = 200,
             nullspace_gain: float = 0.5, damping: float = 0.0) -> np.ndarray:
    """Joint angles that put the gripper point on ``target``: the paper's pseudo-inverse method.

    Each iteration (eqs. 7-9, iterated to a tolerance) takes ``e = target - fk(q)`` and the step

    ``dq = J^+ e + (I - J^+ J) * nullspace_gain * (q_rest - q)``,  ``q <- q + alpha dq``

    with ``J^+ = J^T (J J^T)^-1`` the right pseudo-inverse of eq. (8) and the paper's arbitrary
    vector P chosen as a pull toward the rest posture ``q_rest``. Safeguards, so that the
    iteration converges from a reasonable seed:

    * the step is limited to 0.5 rad per joint and shortened by backtracking (halving
      ``alpha``) until ``|e|`` decreases (a step with the null-space term may leave ``|e|`` up
      to 1e-4 reach, the second-order error of moving along the curved self-motion manifold);
    * after a step whose null-space part raised ``|e|``, pure task steps ``J^+ e`` follow until
      ``|e| <= tol`` again (predictor-corrector), and if that step needed backtracking the
      null-space gain is halved for the rest of the solve. Neither changes the answer (the
      fixed point ``e = 0``, ``(I - J^+ J)(q_rest - q) = 0``), only the way there; it matters
      near the outer boundary of the workspace, where the self-motion manifold is small and
      strongly curved. A target exactly on the boundary (J singular there) converges slowly.

    It stops when ``|e| <= tol`` and the null-space pull has settled
    (``nullspace_gain * |(I - J^+ J)(q_rest - q)| * reach <= tol``); if only the null-space
    part is still moving at ``max_iter``, the last iterate with ``|e| <= tol`` is returned.

    Redundancy resolution: the arm has one redundant degree of freedom in the x-z task. The
    null-space term drives the solution, along the self-motion manifold of ``target``, toward
    the rest posture (``q_rest``, default ``q_seed``), to a point where the projected pull
    vanishes: a stationary point (in practice a local minimum) of ``|q - q_rest|`` there. The result is therefore a *local* solution near the seed and rest posture: another
    seed may give another (equally valid) branch, e.g. elbow up instead of elbow down.

    Parameters
    ----------
    model : uam_control.arm.ArmModel
        The arm (``fk``, ``jacobian``, ``base``, ``reach``, ``q_lower``, ``q_upper``).
    target : array_like (2,)
        Gripper point [x, z] in the body frame (m).
    q_seed : array_like (3,)
        Initial joint angles of the iteration (rad).
    q_rest : array_like (3,), optional
        Rest posture the null-space term pulls toward; defaults to ``q_seed``.
    tol : float
        Tolerance on the task residual ``|target - fk(q)|`` (m).
    max_iter : int
        Maximum number of iterations.
    nullspace_gain : float
        Gain of the null-space pull (>= 0; 0 disables it, (0, 1] is the useful range).
    damping : float
        Damped least squares factor lambda (m): ``J^+ = J^T (J J^T + lambda^2 I)^-1`` in the
        task step; use a small positive value near a singularity. 0 (default) is the paper's
        pseudo-inverse. The null-space projector always uses the undamped pseudo-inverse, so
        the converged point is still an exact solution.

    Returns
    -------
    q : ndarray (3,)
        Joint angles (rad), each reduced modulo 2 pi to the representative nearest the middle
        of its joint range, within ``[q_lower, q_upper]`` (checked with a 1e-8 rad slack).

    Raises
    ------
    ValueError
        A NaN/Inf or wrongly shaped input, or a bad option value.
    UnreachableTargetError
        The target is farther from joint 1 (``model.base``) than ``model.reach`` or closer than
        the inner radius (:func:`inner_radius`); the iteration did not converge within
        ``max_iter`` to ``tol``; or the converged solution violates a joint limit. The message
        gives the numbers.
    """
    return solve_ik_info(model, target, q_seed, q_rest=q_rest, tol=tol, max_iter=max_iter,
                         nullspace_gain=nullspace_gain, damping=damping).q


def workspace_monte_carlo(model, n: int = 1000, seed: int = 0):
    """Monte Carlo workspace of the gripper point, eq. (35) of the paper (its figure 3).

    ``q_i = q_i,min + (q_i,max - q_i,min) * rand``, then ``points = fk(q)``.

    Decision: eq. (35) writes ``randn(0, 1)``, a *normal* random number, which would place
    about half the samples outside ``[q_min, q_max]`` (any sample below 0 or above 1), i.e.
    outside the joint limits. The method of the paper's reference [56] samples uniformly;
    here the factor is **uniform on [0, 1)** (numpy ``Generator.random``), so every sample
    respects the joint limits.

    Parameters
    ----------
    model : uam_control.arm.ArmModel
    n : int
        Number of samples (the paper uses 1000).
    seed : int
        Seed of the ``numpy.random.default_rng`` generator: equal seeds give equal samples.

    Returns
    -------
    points : ndarray (n, 2)
        Gripper points [x, z] (m) in the body frame.
    q : ndarray (n, 3)
        The sampled joint angles (rad), within ``[q_lower, q_upper]``.
    """
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"n = {n!r} must be a non-negative integer")
    n = int(n)
    rng = np.random.default_rng(seed)
    lo = np.asarray(model.q_lower, dtype=float)
    hi = np.asarray(model.q_upper, dtype=float)
    q = lo + (hi - lo) * rng.random((n, 3))
    points = np.empty((n, 2))
    for k in range(n):
        points[k] = model.fk(q[k])
    return points, q
