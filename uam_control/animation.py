"""An animation of one run: the arm, the grasped target, the paths and the contact force.

ROS-free. It works from arrays, a :class:`uam_control.result.SimResult` (the joint angles,
X_d, X_r, X and F_e over time; ``uam-analyze`` rebuilds one from a recording alone) and the
:class:`uam_control.config.Config` of that run (for a recording, the parameters it holds,
not the installed defaults), and draws per frame, in the body frame (x forward, z down,
drawn down):

* the hovering quadrotor, a schematic (its size is not a parameter of the model: drawn
  in proportion to the arm's reach), fixed, since the arm is modelled in the body frame
  (the hover motion enters as a base acceleration, not as a drawn motion);
* the arm as a stick figure: joint 1 at ``arm.base_position``, the three links, the tool
  segment to the gripper point and the gripper, the points being
  :meth:`uam_control.arm.ArmModel.joint_positions` of the recorded q (the model's own
  forward kinematics, eq. 3);
* the grasped cylinder at p_o and its tether, a spring from the anchor (the start point's
  gripper position plus ``target.anchor_offset``, as :class:`uam_sim.plant.Plant` places
  it) to p_o. p_o is not recorded: it follows from the recorded F_e and X through the
  grasp coupling of the plant, ``F_e = k_g (X - p_o) + b_g (Xdot - v_o)``, i.e.
  ``b_g e' + k_g e = F_e`` for ``e = X - p_o``, integrated exactly over each tick with F_e
  held (:func:`target_positions`). With the default k_g the cylinder sits within a
  millimetre of the gripper;
* X_d, the planned path (the whole run, dashed) and its point now; X_r, the
  impedance-shaped reference, and X, the gripper point, as trails up to now;
* F_e, the force of the gripper on the target, as an arrow from the gripper point,
  ``scale`` metres per newton, with a reference arrow in the corner (quiverkey) for the
  scale;
* the time, ``|F_e|`` and ``|X_r - X|`` in a label, and the case and controller in the title.

Frames are taken at ``fps`` per second of simulated time (the nearest tick), at most
``max_frames`` (then evenly over the run), and played at real time. Formats: GIF (Pillow,
the default), MP4 (needs ffmpeg on PATH) and HTML (matplotlib's HTMLWriter, frames
embedded: one file).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

# matplotlib is imported where a figure is made (AnimationFigure): the options and constants
# here are read by uam-case's argument parser, before a run, which must not wait 0.4 s for it.

__all__ = ["FORMATS", "DEFAULT_FPS", "DEFAULT_MAX_FRAMES", "AnimationError", "Scene",
           "scene_from_result", "target_positions", "frame_ticks", "frame_geometry",
           "force_scale", "AnimationFigure", "AnimationInfo", "write_animation", "render_frame",
           "ffmpeg_available"]

FORMATS = ("gif", "mp4", "html")
DEFAULT_FPS = 25.0
DEFAULT_MAX_FRAMES = 250
DEFAULT_DPI = 80
_FIGSIZE = (8.0, 5.0)

_ARM_COLOR = "0.15"
_XD_COLOR = "k"
_XR_COLOR = "#9467bd"
_FORCE_COLOR = "#17becf"
_TARGET_COLOR = "#f2c14e"
_TETHER_COLOR = "0.45"
_QUAD_COLOR = "0.35"


class AnimationError(ValueError):
    """The animation cannot be made: arrays of the wrong shape or not finite, an unknown
    format, or a writer that is not installed. The message says which."""


@dataclass(frozen=True)
class Scene:
    """Everything an animation draws, per tick (N ticks, SI units, body frame [x, z]).

    Attributes
    ----------
    t : (N,) s
    q : (N, 3) rad
        Link-side joint angles (the truth when the run had sensor models).
    X, Xd, Xr : (N, 2) m
        Gripper point, planned reference X_d, impedance-shaped reference X_r.
    F_e : (N, 2) N
        Force of the gripper on the target.
    target : (N, 2) m
        The grasped cylinder p_o (:func:`target_positions`).
    anchor : (2,) m
        The tether's anchor.
    points : (N, 5, 2) m
        The stick figure: joint 1, joints 2 and 3, end of link 3, gripper point
        (:meth:`uam_control.arm.ArmModel.joint_positions` of q).
    base : (2,) m
        Joint 1 (``arm.base_position``).
    reach : float, m
        Sum of the link lengths and the tool length.
    title : str
    controller : str
        The algorithm (for the colour of X, as in the figures).
    """
    t: np.ndarray
    q: np.ndarray
    X: np.ndarray
    Xd: np.ndarray
    Xr: np.ndarray
    F_e: np.ndarray
    target: np.ndarray
    anchor: np.ndarray
    points: np.ndarray
    base: np.ndarray
    reach: float
    title: str = ""
    controller: str = ""
    #: On the whole aircraft (``engine='uam'``): per tick the arm frame B's origin (N, 2) and
    #: its rotation in the x-z plane (N, 2, 2) in the world W. Every other field is then
    #: already in W (the anchor stays where it is: B = W at t = 0), and the quadrotor is drawn
    #: moving with B. None: the hovering arm, drawn in B.
    origin: np.ndarray | None = None
    rotation: np.ndarray | None = None
    #: the arm frame B's origin in the vehicle's body frame [x, z] (the aircraft only)
    mount: np.ndarray | None = None


def _xz_rotation(quat_wxyz: np.ndarray) -> np.ndarray:
    """(N, 2, 2): the x-z block of each body-to-world rotation (w x y z quaternions)."""
    w, x, y, z = (quat_wxyz[:, i] for i in range(4))
    R = np.empty((len(w), 2, 2))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * z - w * y)
    R[:, 1, 1] = 1 - 2 * (x * x + y * y)
    return R


def to_world(p: np.ndarray, origin: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Points of B (N, ..., 2) in W: origin + R p, tick by tick."""
    p = np.asarray(p, dtype=float)
    flat = p.reshape(len(p), -1, 2)
    out = origin[:, None, :] + np.einsum("nij,nkj->nki", rotation, flat)
    return out.reshape(p.shape)


def _array(name: str, a: Any, shape: tuple) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise AnimationError(f"{name}: expected shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise AnimationError(f"{name}: contains NaN or infinite values")
    return arr


def target_positions(X, F_e, dt: float, grasp_stiffness: float, grasp_damping: float) -> np.ndarray:
    """The grasped cylinder p_o from the gripper point X and the contact force F_e.

    The plant's grasp coupling (``uam_sim.plant``), ``F_e = k_g (X - p_o) + b_g (Xdot - v_o)``,
    is for ``e = X - p_o`` the first-order equation ``b_g e' + k_g e = F_e``. With F_e held
    over each tick, exactly: ``e_{k+1} = F_k / k_g + (e_k - F_k / k_g) exp(-k_g dt / b_g)``,
    from ``e_0 = F_0 / k_g`` (at rest). With ``b_g = 0``, ``e = F_e / k_g``.

    Parameters
    ----------
    X, F_e : (N, 2) m, N
    dt : float, s
    grasp_stiffness, grasp_damping : float, N/m, N s/m

    Returns
    -------
    p_o : (N, 2) m
    """
    X = np.asarray(X, dtype=float)
    F = np.asarray(F_e, dtype=float)
    k, b = float(grasp_stiffness), float(grasp_damping)
    static = F / k
    if b <= 0.0:
        return X - static
    decay = math.exp(-k * dt / b)
    e = np.empty_like(F)
    e[0] = static[0]
    for i in range(1, len(F)):
        e[i] = static[i - 1] + (e[i - 1] - static[i - 1]) * decay
    return X - e


def scene_from_result(result: Any, cfg: Any, title: str | None = None) -> Scene:
    """The scene of a run: its SimResult and the Config it ran with.

    The geometry (link lengths, base, tool), the grasp coupling and the tether anchor come
    from ``cfg`` (for a recording: the parameters recorded with it). Raises AnimationError
    for arrays of the wrong shape, NaN or Inf, or fewer than one tick.
    """
    from uam_control.arm import ArmModel

    t = _array("t", result.t, (None,))
    n = len(t)
    if n == 0:
        raise AnimationError("the run has no tick")
    q = _array("q", result.q, (n, 3))
    X = _array("X", result.X, (n, 2))
    Xd = _array("Xd", result.Xd, (n, 2))
    Xr = _array("Xr", result.Xr, (n, 2))
    F = _array("F_e", result.F_e, (n, 2))
    arm = ArmModel(cfg.arm)
    points = np.array([arm.joint_positions(qi) for qi in q])
    dt = float(cfg.simulation.dt)
    tg = cfg.target
    target = target_positions(X, F, dt, tg.grasp_stiffness, tg.grasp_damping)
    case = getattr(result, "case", "") or ""
    ctrl = getattr(result, "controller", "") or ""
    try:
        start = cfg.case_params(case).start
    except Exception:  # noqa: BLE001 - an unknown case: the first recorded gripper point
        start = X[0]
    anchor = np.asarray(start, dtype=float) + np.asarray(tg.anchor_offset, dtype=float)
    if title is None:
        from uam_control.metrics import CONTROLLER_LABELS
        title = f"{case} / {CONTROLLER_LABELS.get(ctrl, ctrl)}".strip(" /")
    origin = rotation = None
    veh = (getattr(result, "meta", None) or {}).get("vehicle")
    if veh is not None and "position" in veh and "quaternion" in veh:
        # the whole aircraft: B moves with the vehicle; draw everything in the world W
        pos = _array("vehicle position", np.asarray(veh["position"])[:n], (n, 3))
        quat = _array("vehicle quaternion", np.asarray(veh["quaternion"])[:n], (n, 4))
        rotation = _xz_rotation(quat)
        mount = np.asarray(cfg.vehicle.arm_mount, dtype=float)
        origin = pos[:, [0, 2]] + rotation @ mount
        X, Xd, Xr, target = (to_world(a, origin, rotation) for a in (X, Xd, Xr, target))
        points = to_world(points, origin, rotation)
        F = np.einsum("nij,nj->ni", rotation, F)
        title = f"{title} (whole aircraft, world frame)"
    return Scene(t=t, q=q, X=X, Xd=Xd, Xr=Xr, F_e=F, target=target, anchor=anchor,
                 points=points, base=np.array(arm.base), reach=float(arm.reach), title=title,
                 controller=ctrl, origin=origin, rotation=rotation,
                 mount=None if origin is None else mount)


def frame_ticks(t, fps: float = DEFAULT_FPS, max_frames: int = DEFAULT_MAX_FRAMES
                ) -> tuple[np.ndarray, float]:
    """The ticks drawn, and the playback rate that shows them at real time.

    Frames at ``t[0] + i / fps`` (each the nearest tick), the last one at the run's end at
    most; more than ``max_frames`` of those: ``max_frames`` evenly from the first tick to
    the last, played at ``(max_frames - 1) / duration`` frames per second.

    Returns
    -------
    ticks : (F,) int
        Indices into ``t``.
    play_fps : float
        Frames per second of the file.
    """
    t = np.asarray(t, dtype=float)
    if not (math.isfinite(fps) and fps > 0):
        raise AnimationError(f"fps = {fps!r}: must be > 0")
    if int(max_frames) != max_frames or max_frames < 1:
        raise AnimationError(f"max_frames = {max_frames!r}: must be an integer >= 1")
    duration = float(t[-1] - t[0])
    n = int(math.floor(duration * fps + 1e-9)) + 1
    play = float(fps)
    if n > max_frames:
        n = int(max_frames)
        times = np.linspace(t[0], t[-1], n)
        play = (n - 1) / duration if n > 1 else float(fps)
    else:
        times = t[0] + np.arange(n) / fps
    idx = np.searchsorted(t, times)
    idx = np.clip(idx, 0, len(t) - 1)
    prev = np.clip(idx - 1, 0, len(t) - 1)
    nearer = np.abs(t[prev] - times) <= np.abs(t[idx] - times)
    return np.where(nearer, prev, idx).astype(int), play


def _nice(x: float) -> float:
    """The largest of 1, 2, 5 times a power of ten that is <= x (x > 0)."""
    e = math.floor(math.log10(x))
    m = x / 10 ** e
    return (5 if m >= 5 else 2 if m >= 2 else 1) * 10.0 ** e


def force_scale(F_e, reach: float) -> tuple[float, float]:
    """Arrow scale (m/N) and the reference force (N) of the scale arrow.

    The largest |F_e| is drawn at most 0.3 reach long (a round scale: 1, 2 or 5
    times a power of ten m/N); the reference is a round force of about half the largest.
    Without any force: 0.01 m/N, reference 1 N.
    """
    fmax = float(np.max(np.linalg.norm(np.asarray(F_e, dtype=float), axis=1), initial=0.0))
    if not fmax > 1e-9:
        return 0.01, 1.0
    scale = _nice(0.3 * reach / fmax)
    return scale, _nice(0.5 * fmax)


def frame_geometry(scene: Scene, i: int, scale: float) -> dict[str, np.ndarray]:
    """What frame (tick) ``i`` draws, in data coordinates (m).

    Returns a dict: ``links`` (5, 2) the stick figure, ``arrow`` (2, 2) the force arrow's
    tail (the gripper point) and tip (tail + scale F_e), ``target`` (2,), ``tether`` (M, 2)
    the spring from the anchor to the target, ``X``, ``Xr`` (i+1, 2) the trails, ``Xd_now``
    (2,) and ``gripper`` (3, 2) the jaws' polyline.
    """
    pts = scene.points[i]
    tail = scene.X[i]
    return {
        "links": pts,
        "arrow": np.array([tail, tail + scale * scene.F_e[i]]),
        "target": scene.target[i],
        "tether": _spring(scene.anchor, scene.target[i], 0.025 * scene.reach),
        "X": scene.X[:i + 1],
        "Xr": scene.Xr[:i + 1],
        "Xd_now": scene.Xd[i],
        "gripper": _gripper(pts[-2], pts[-1], 0.06 * scene.reach),
    }


def _spring(a, b, width: float, coils: int = 8) -> np.ndarray:
    """A zigzag from a to b: straight leads, ``coils`` zigzags between them."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.hypot(*d))
    if length < 1e-9:
        return np.array([a, b])
    u = d / length
    nrm = np.array([-u[1], u[0]])
    m = 2 * coils + 1
    s = np.linspace(0.15, 0.85, m)
    side = np.zeros(m)
    side[1:-1] = np.where(np.arange(1, m - 1) % 2 == 1, 1.0, -1.0)
    zig = a + np.outer(s * length, u) + np.outer(side * width, nrm)
    return np.vstack([a, zig, b])


def _gripper(p_end, p_grip, size: float) -> np.ndarray:
    """Two jaws around the gripper point, open along the tool's direction: a U shape."""
    d = np.asarray(p_grip, float) - np.asarray(p_end, float)
    n = float(np.hypot(*d))
    u = d / n if n > 1e-12 else np.array([1.0, 0.0])
    w = np.array([-u[1], u[0]])
    c = np.asarray(p_grip, float) - 0.5 * size * u
    h = 0.5 * size
    return np.array([c + h * w + size * u, c + h * w, c - h * w, c - h * w + size * u])


class AnimationFigure:
    """The figure of a scene and its artists; :meth:`draw` sets them to a tick.

    Parameters
    ----------
    scene : Scene
    ticks : (F,) int, optional
        The ticks that will be drawn (for the axis limits: everything they show fits).
        Default: every tick.
    """

    def __init__(self, scene: Scene, ticks=None, dpi: int = DEFAULT_DPI):
        self.scene = scene
        ticks = np.arange(len(scene.t)) if ticks is None else np.asarray(ticks, dtype=int)
        self.scale, self.f_ref = force_scale(scene.F_e[ticks], scene.reach)
        import matplotlib
        if "matplotlib.pyplot" not in sys.modules:
            matplotlib.use("Agg")
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
        from matplotlib.patches import Circle
        fig = Figure(figsize=_FIGSIZE, dpi=dpi)
        # a fixed layout (the axes box shrinks to equal aspect inside it): nothing moves
        # from frame to frame and the labels stay inside the figure
        fig.subplots_adjust(left=0.1, right=0.73, bottom=0.1, top=0.92)
        ax = fig.add_subplot()
        self.fig, self.ax = fig, ax
        r = scene.reach
        # the quadrotor: a schematic, in proportion to the arm
        half = 0.35 * r
        rotor = 0.16 * r
        lift = 0.04 * r
        bx, bz = scene.base
        # the schematic in B: airframe, rotor posts, rotors, the arm's mount (polylines),
        # centred on B's origin, or on the vehicle's centre of mass (-mount in B) on the aircraft
        cx, cz = (0.0, 0.0) if scene.mount is None else (-scene.mount[0], -scene.mount[1])
        self._quad_b = [np.array([[cx - half, cz], [cx + half, cz]])]
        for sx in (cx - half, cx + half):
            self._quad_b += [np.array([[sx, cz], [sx, cz - lift]]),
                             np.array([[sx - rotor, cz - lift], [sx + rotor, cz - lift]])]
        self._quad_b.append(np.array([[bx, cz], [bx, bz]]))
        styles = [dict(lw=5, solid_capstyle="round", label="quadrotor (schematic)")] + \
            [dict(lw=2), dict(lw=2.5, alpha=0.7)] * 2 + [dict(lw=3)]
        self.quad = [ax.plot(*seg.T, color=_QUAD_COLOR, **st)[0] for seg, st in zip(self._quad_b, styles)]
        quad = np.vstack(self._quad_b)
        if scene.origin is not None:
            quad = to_world(np.broadcast_to(quad, (len(ticks),) + quad.shape).copy(),
                            scene.origin[ticks], scene.rotation[ticks]).reshape(-1, 2)
        self._quad_extent = np.array([quad.min(axis=0), quad.max(axis=0)])
        # the whole plan, dashed; the anchor
        ax.plot(scene.Xd[:, 0], scene.Xd[:, 1], color=_XD_COLOR, ls="--", lw=1, alpha=0.5,
                label="$X_d$ planned path")
        ax.plot(*scene.anchor, ls="none", marker="s", ms=6, color=_TETHER_COLOR,
                label="tether anchor")
        from uam_control.plots import controller_style
        xcolor = controller_style(scene.controller, 0)["color"]
        self.tether, = ax.plot([], [], color=_TETHER_COLOR, lw=1.2, label="tether")
        self.target = Circle((0, 0), 0.03 * r, facecolor=_TARGET_COLOR, edgecolor="k", lw=1,
                             zorder=2, label="grasped cylinder")
        ax.add_patch(self.target)
        self.xr_trail, = ax.plot([], [], color=_XR_COLOR, ls="-.", lw=1.2,
                                 label="$X_r$ impedance-shaped")
        self.x_trail, = ax.plot([], [], color=xcolor, lw=1.6, label="$X$ actual (trail)")
        self.links, = ax.plot([], [], color=_ARM_COLOR, lw=4, marker="o", markevery=[0, 1, 2],
                              ms=7, mfc="white", mec=_ARM_COLOR, mew=1.5, solid_capstyle="round",
                              zorder=4, label="arm (joints 1-3)")
        self.gripper, = ax.plot([], [], color=_ARM_COLOR, lw=2.5, zorder=4)
        self.xd_now, = ax.plot([], [], ls="none", marker="x", ms=9, mew=2, color=_XD_COLOR,
                               zorder=5, label="$X_d$ now")
        self.arrow = ax.quiver([0.0], [0.0], [0.0], [0.0], angles="xy", scale_units="xy",
                               scale=1.0 / self.scale, color=_FORCE_COLOR, width=0.006,
                               zorder=6)
        # the force scale and the time label in the right-hand column, off the scene
        self.key = ax.quiverkey(self.arrow, 0.80, 0.2, self.f_ref,
                                f"{self.f_ref:g} N ({self.scale * 1000 * self.f_ref:g} mm)",
                                labelpos="E", coordinates="figure", color=_FORCE_COLOR,
                                fontproperties={"size": 8})
        fig.text(0.75, 0.26, "$F_e$ scale:", fontsize=8, va="bottom")
        self.label = fig.text(0.75, 0.86, "", va="top", ha="left", fontsize=9,
                              family="monospace",
                              bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
        xlim, zlim = self._limits(ticks)
        ax.set_xlim(*xlim)
        ax.set_ylim(zlim[1], zlim[0])      # z down, drawn down
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (forward) [m]")
        ax.set_ylabel("z (down) [m]")
        ax.set_title(scene.title or "run")
        ax.grid(True, alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        handles.append(Line2D([], [], color=_FORCE_COLOR, lw=2.5, marker=">", ms=6))
        labels.append("$F_e$ contact force")
        fig.legend(handles, labels, loc="center left", bbox_to_anchor=(0.74, 0.52), fontsize=8,
                   frameon=False)
        self.moving = [self.tether, self.target, self.xr_trail, self.x_trail, self.links,
                       self.gripper, self.xd_now, self.arrow, self.label]
        if scene.origin is not None:
            self.moving += self.quad
        self.i = None

    def _limits(self, ticks) -> tuple[tuple[float, float], tuple[float, float]]:
        s = self.scene
        geo = [s.points[ticks].reshape(-1, 2), s.X, s.Xd, s.Xr, s.target[ticks],
               s.anchor[None, :], s.X[ticks] + self.scale * s.F_e[ticks], self._quad_extent]
        allp = np.vstack(geo)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        pad = 0.08 * s.reach
        return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)

    def draw(self, i: int) -> dict[str, np.ndarray]:
        """Set every moving artist to tick ``i``; returns :func:`frame_geometry`."""
        s = self.scene
        g = frame_geometry(s, i, self.scale)
        self.links.set_data(g["links"][:4, 0], g["links"][:4, 1])
        tool = g["links"][3:]
        self.gripper.set_data(np.r_[tool[:, 0], np.nan, g["gripper"][:, 0]],
                              np.r_[tool[:, 1], np.nan, g["gripper"][:, 1]])
        self.target.set_center(tuple(g["target"]))
        self.tether.set_data(g["tether"][:, 0], g["tether"][:, 1])
        self.x_trail.set_data(g["X"][:, 0], g["X"][:, 1])
        self.xr_trail.set_data(g["Xr"][:, 0], g["Xr"][:, 1])
        self.xd_now.set_data([g["Xd_now"][0]], [g["Xd_now"][1]])
        if s.origin is not None:
            o, R = s.origin[i], s.rotation[i]
            for line, seg in zip(self.quad, self._quad_b):
                w = o + seg @ R.T
                line.set_data(w[:, 0], w[:, 1])
        self.arrow.set_offsets(g["arrow"][:1])
        self.arrow.set_UVC([s.F_e[i, 0]], [s.F_e[i, 1]])
        err = 1000 * float(np.hypot(*(s.Xr[i] - s.X[i])))
        self.label.set_text(f"t = {s.t[i]:6.3f} s\n|F_e| = {float(np.hypot(*s.F_e[i])):6.3f} N\n"
                            f"|X_r - X| = {err:.3f} mm")
        self.i = i
        return g


def ffmpeg_available() -> bool:
    """Whether matplotlib finds ffmpeg (for mp4)."""
    from matplotlib import animation
    return animation.writers.is_available("ffmpeg")


@dataclass(frozen=True)
class AnimationInfo:
    """What :func:`write_animation` wrote."""
    path: Path
    frames: int
    fps: float           # playback frames per second (real time)
    seconds: float       # wall time taken


def _gif_frames(af: AnimationFigure, ticks, progress) -> list:
    """The frames as palette images sharing one palette (Pillow), drawn by blitting: the
    static part of the figure is drawn once, each frame redraws only what moves."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    canvas = FigureCanvasAgg(af.fig)
    moving = af.moving
    for a in moving:
        a.set_animated(True)
    af.draw(int(ticks[0]))
    canvas.draw()
    background = canvas.copy_from_bbox(af.fig.bbox)

    def render(i: int) -> np.ndarray:
        canvas.restore_region(background)
        af.draw(i)
        for a in moving:
            af.fig.draw_artist(a)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    rgb = [render(int(i)) for i in (ticks[0], ticks[len(ticks) // 2], ticks[-1])]
    palette = Image.fromarray(np.vstack(rgb)).quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    frames = []
    for n, i in enumerate(ticks):
        im = Image.fromarray(render(int(i)))
        frames.append(im.quantize(palette=palette, dither=Image.Dither.NONE))
        if progress is not None:
            progress(n + 1, len(ticks))
    for a in moving:
        a.set_animated(False)
    return frames


def write_animation(scene: Scene, out, *, fmt: str | None = None, fps: float = DEFAULT_FPS,
                    max_frames: int = DEFAULT_MAX_FRAMES, dpi: int = DEFAULT_DPI,
                    progress: Callable[[int, int], None] | None = None) -> AnimationInfo:
    """Write the animation of ``scene`` to ``out``.

    Parameters
    ----------
    scene : Scene
    out : path
        The file; its suffix is replaced by the format's (``.gif``, ``.mp4``, ``.html``).
    fmt : 'gif' | 'mp4' | 'html', optional
        Default: from the suffix of ``out`` if it is one of these, else gif.
    fps : float
        Frames per second of simulated time (:func:`frame_ticks`).
    max_frames : int
    dpi : int
        Pixels per inch of the 8 x 5 inch figure (80: 640 x 400 pixels).
    progress : callable(done, total), optional
        Called after each frame.

    Returns
    -------
    AnimationInfo

    Raises
    ------
    AnimationError
        An unknown format, or mp4 without ffmpeg.

    Notes
    -----
    GIF: drawn by blitting and quantised to one shared 256-colour palette (Pillow), looped,
    each frame shown ``1 / play_fps`` s (GIF stores hundredths of a second). MP4 and HTML
    go through matplotlib's FFMpegWriter and HTMLWriter (each frame drawn whole: slower).
    """
    t0 = time.perf_counter()
    out = Path(out)
    suffix = out.suffix.lstrip(".").lower()
    if fmt is None:
        fmt = suffix if suffix in FORMATS else "gif"
    if fmt not in FORMATS:
        raise AnimationError(f"format {fmt!r}: must be one of {', '.join(FORMATS)}")
    if fmt == "mp4" and not ffmpeg_available():
        raise AnimationError("mp4 needs ffmpeg on PATH (not found here): write gif or html")
    out = out.with_suffix("." + fmt)
    ticks, play = frame_ticks(scene.t, fps, max_frames)
    out.parent.mkdir(parents=True, exist_ok=True)
    af = AnimationFigure(scene, ticks, dpi=dpi)
    if fmt == "gif":
        frames = _gif_frames(af, ticks, progress)
        frames[0].save(out, save_all=True, append_images=frames[1:], loop=0,
                       duration=round(1000.0 / play), disposal=1)
    else:
        from matplotlib import animation
        if fmt == "mp4":
            writer = animation.FFMpegWriter(fps=play, codec="h264",
                                            extra_args=["-pix_fmt", "yuv420p"])
        else:
            writer = animation.HTMLWriter(fps=play, embed_frames=True)
        with writer.saving(af.fig, str(out), dpi):
            for n, i in enumerate(ticks):
                af.draw(int(i))
                writer.grab_frame()
                if progress is not None:
                    progress(n + 1, len(ticks))
    return AnimationInfo(out, len(ticks), play, time.perf_counter() - t0)


def render_frame(scene: Scene, out, t: float | None = None, *, dpi: int = 100,
                 fps: float = DEFAULT_FPS, max_frames: int = DEFAULT_MAX_FRAMES) -> Path:
    """One frame as PNG: the tick nearest ``t`` (default: the middle of the run), drawn
    with the axis limits of the whole animation."""
    ticks, _ = frame_ticks(scene.t, fps, max_frames)
    t = float(scene.t[len(scene.t) // 2]) if t is None else float(t)
    i = int(np.argmin(np.abs(scene.t - t)))
    af = AnimationFigure(scene, np.union1d(ticks, [i]), dpi=dpi)
    af.draw(i)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    af.fig.savefig(out, dpi=dpi, format="png")
    return out
