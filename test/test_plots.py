"""Unit tests of uam_control.plots on small synthetic runs."""
import numpy as np
import pytest
from matplotlib import image as mpimg

from uam_control import plots
from uam_control.result import SimResult

pytestmark = pytest.mark.unit

CONTROLLERS = ("fontsm_dob", "pd_leso", "fontsm")


def _run(controller, case, k, T=2.0, dt=5e-3):
    """Synthetic run: first-order approach to the target, ripple scaled by k."""
    t = np.arange(0.0, T + dt / 2, dt)
    n = len(t)
    if case == "case1":
        Xd = np.tile([0.4, 0.3], (n, 1))
    else:
        s = np.clip(t / T, 0, 1)
        blend = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        Xd = np.array([0.482, 0.160]) + np.outer(blend, [0.312 - 0.482, 0.384 - 0.160])
    ripple = 0.01 * k * np.sin(2 * np.pi * 8 * t)[:, None]
    X = Xd * (1 - np.exp(-t / (0.1 * k)))[:, None] + ripple
    Xr = Xd - 0.002 * k
    u = np.column_stack([k * np.cos(20 * t), -k * np.sin(20 * t)]) * np.exp(-t)[:, None]
    F = np.column_stack([0.5 * k * (1 - np.exp(-t)), k * np.exp(-3 * t)])
    q_ref = np.column_stack([np.sin(t), 0.5 * t ** 2, np.cos(t)])
    z2, z3 = np.zeros((n, 2)), np.zeros((n, 3))
    dist = np.column_stack([np.sin(5 * t), 0.5 * np.cos(3 * t)])
    return SimResult(case=case, controller=controller, t=t, X=X, Xdot=z2, Xd=Xd, Xr=Xr, u=u,
                     tau=z3, tau_applied=z3, F_e=F, q=z3, qdot=z3, theta=z3, q_ref=q_ref,
                     disturbance=dist, base_accel=z2, phi_hat=z2, s=z2, meta={"case": case})


def _runs(case, names=CONTROLLERS):
    return {c: _run(c, case, k=i + 1) for i, c in enumerate(names)}


def _assert_png(path, min_side=200):
    assert path.suffix == ".png" and path.stat().st_size > 5000
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert min(img.shape[:2]) >= min_side
    assert float(np.var(img[..., :3])) > 0  # not blank


def _line(fig, gid):
    found = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(found) == 1, gid
    return found[0]


def test_case1_files(tmp_path):
    paths = plots.plot_case(_runs("case1"), tmp_path / "out", "case1")
    names = [p.name for p in paths]
    assert names == ["case1_fig05_x.png", "case1_fig06_z.png", "case1_fig07_ux.png",
                     "case1_fig08_uz.png", "case1_fig09_fex.png", "case1_fig10_fez.png"]
    for p in paths:
        _assert_png(p)
    # 6.4 x 4.0 in at 120 dpi
    assert mpimg.imread(paths[0]).shape[:2] == (480, 768)


def test_case2_files(tmp_path):
    paths = plots.plot_case(_runs("case2"), tmp_path, "case2")
    nums = [int(p.name.split("_fig")[1][:2]) for p in paths]
    assert nums == list(range(11, 21))
    assert {p.name for p in paths} >= {"case2_fig11_joints.png", "case2_fig12_path.png",
                                       "case2_fig15_std.png", "case2_fig16_rmse.png"}
    for p in paths:
        _assert_png(p)


def test_lines_carry_controller_data():
    runs = _runs("case1")
    figs = plots.make_case_figures(runs, "case1")
    fig = figs["case1_fig05_x"]
    for c, r in runs.items():
        ln = _line(fig, f"{c}:X")
        np.testing.assert_array_equal(ln.get_xdata(), r.t)
        np.testing.assert_array_equal(ln.get_ydata(), r.X[:, 0])
        assert ln.get_label() == plots.LABELS[c]
        assert ln.get_color() == plots.COLORS[c]
        np.testing.assert_array_equal(_line(fig, f"{c}:Xr").get_ydata(), r.Xr[:, 0])
    fez = figs["case1_fig10_fez"]
    np.testing.assert_array_equal(_line(fez, "pd_leso:F_e").get_ydata(), runs["pd_leso"].F_e[:, 1])
    uz = figs["case1_fig08_uz"]
    np.testing.assert_array_equal(_line(uz, "fontsm:u").get_ydata(), runs["fontsm"].u[:, 1])
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[:4] == ["$X_d$ (planned)", "FONTSM-DOB", "PD-LESO", "FONTSM"]


def _n_insets(fig):
    return sum(len(ax.child_axes) for ax in fig.axes)


def test_insets_present_where_informative():
    figs = plots.make_case_figures(_runs("case1"), "case1")
    # Step response: settling zoom magnifies the small ripple around the target.
    assert _n_insets(figs["case1_fig05_x"]) == 1
    assert _n_insets(figs["case1_fig07_ux"]) == 1
    # A flat signal gets no inset.
    runs = _runs("case1")
    for r in runs.values():
        r.F_e[:] = 1.0
    figs = plots.make_case_figures(runs, "case1")
    assert _n_insets(figs["case1_fig09_fex"]) == 0


def test_case2_joint_path_and_bars():
    runs = _runs("case2")
    figs = plots.make_case_figures(runs, "case2")
    joints = figs["case2_fig11_joints"]
    r = runs["fontsm_dob"]
    axq, axqd, axqdd = joints.axes
    # q_ref[:,1] = t^2/2: derivative t, second derivative 1. Second-order central and
    # one-sided differences (edge_order=2) are exact for quadratics, ends included.
    np.testing.assert_array_equal(axq.get_lines()[1].get_ydata(), r.q_ref[:, 1])
    np.testing.assert_allclose(axqd.get_lines()[1].get_ydata(), r.t, atol=1e-9)
    np.testing.assert_allclose(axqdd.get_lines()[1].get_ydata(), 1.0, atol=1e-6)
    path = figs["case2_fig12_path"]
    ax = path.axes[0]
    assert ax.yaxis_inverted()
    np.testing.assert_array_equal(_line(path, "pd_leso:path").get_xdata(), runs["pd_leso"].X[:, 0])
    bars = figs["case2_fig16_rmse"].axes[0]
    heights = {c: [p.get_height() for p in bars.patches if p.get_gid() == f"{c}:rmse"] for c in runs}
    for c, rr in runs.items():
        e = rr.Xr - rr.X
        np.testing.assert_allclose(heights[c], 1e3 * np.sqrt(np.mean(e ** 2, axis=0)))


def test_subset_of_controllers_keeps_colours(tmp_path):
    runs = _runs("case2", names=("fontsm",))
    paths = plots.plot_case(runs, tmp_path, "case2")
    assert len(paths) == 10
    figs = plots.make_case_figures({"pd_leso": runs["fontsm"]}, "case1")
    assert _line(figs["case1_fig05_x"], "pd_leso:X").get_color() == plots.COLORS["pd_leso"]
    with pytest.raises(ValueError, match="no results"):
        plots.make_case_figures({}, "case1")


def test_bad_result_shape():
    runs = _runs("case1", names=("fontsm",))
    runs["fontsm"].X = runs["fontsm"].X[:, :1]
    with pytest.raises(ValueError, match="result.X"):
        plots.make_case_figures(runs, "case1")


def test_workspace_and_disturbance(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal([0.4, 0.3], 0.1, size=(300, 2))
    path = np.column_stack([np.linspace(0.482, 0.312, 50), np.linspace(0.160, 0.384, 50)])
    out = plots.plot_workspace(pts, tmp_path / "fig03_workspace.png", path=path,
                               targets=[[0.4, 0.3], [0.482, 0.160]], base=(0.10, 0.05))
    _assert_png(out)
    out4 = plots.plot_disturbance(_run("fontsm_dob", "case1", 1), tmp_path / "fig04_disturbance.png")
    _assert_png(out4)
    with pytest.raises(ValueError, match="points"):
        plots.plot_workspace(np.zeros((5, 3)), tmp_path / "bad.png")
    with pytest.raises(ValueError, match="NaN"):
        plots.plot_workspace(np.full((5, 2), np.nan), tmp_path / "bad.png")


def test_hover_figures_have_no_paper_number_and_plain_tick_labels():
    """The hover case (not the paper's): its files carry no paper figure number, it has the
    error bars but no joint or path figure, and its response axes print micrometre motions
    about the start point as plain values (no matplotlib offset)."""
    runs = {}
    for i, c in enumerate(CONTROLLERS):
        r = _run(c, "case1", k=i + 1)
        still = np.tile([0.25, 0.35], (len(r.t), 1))
        runs[c] = SimResult(**{**{f: getattr(r, f) for f in SimResult.ARRAY_FIELDS},
                               "case": "hover", "controller": c, "meta": {"case": "hover"},
                               "Xd": still, "Xr": still, "X": still + 1e-5 * r.u})
    figs = plots.make_case_figures(runs, "hover")
    assert set(figs) == {"hover_x", "hover_z", "hover_std", "hover_rmse", "hover_ux", "hover_uz",
                         "hover_fex", "hover_fez"}
    for name in ("hover_x", "hover_z"):
        fig = figs[name]
        fig.canvas.draw()
        for ax in [fig.axes[0], *fig.axes[0].child_axes]:
            assert ax.yaxis.get_major_formatter().get_useOffset() is False, name
