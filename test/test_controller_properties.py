"""Property-based tests of the controllers' and the observer's step functions (hypothesis).

A bad sample must be refused with ValueError *before* any state changes, so that a node can
hold its last command and carry on as if the sample had never come; any good sample within
the arm's range must give a finite command.
"""
import copy

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uam_control import registry
from uam_control.config import load_config
from uam_control.controllers import Reference, make_controller
from uam_sim.simulate import make_observer

pytestmark = pytest.mark.unit

CFG = load_config()
ALGS = tuple(n for n in registry.names() if registry.is_builtin(n))
Q0 = np.array([-0.47, 0.56, 0.70])          # near the Case 2 start: well inside the workspace

bad_float = st.sampled_from([np.nan, np.inf, -np.inf])
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def _inputs(rng_seed=0):
    ctrl_in = {
        "q": Q0.copy(), "qd": np.zeros(3), "F_e": np.zeros(2),
        "ref": Reference(np.array([0.482, 0.160]), np.zeros(2), np.zeros(2), Q0.copy()),
        "phi_hat": np.zeros(2),
    }
    return ctrl_in


def _state(ctrl):
    """Everything that evolves inside a controller, as plain arrays, for comparison."""
    return ctrl.state_snapshot()


def _warm(alg):
    c = make_controller(CFG, alg)
    c.reset()
    x = _inputs()
    for _ in range(5):
        c.step(x["q"], x["qd"], x["F_e"], x["ref"], phi_hat=x["phi_hat"])
    return c, x


@pytest.mark.parametrize("alg", ALGS)
@given(field=st.sampled_from(["q", "qd", "F_e", "X_d", "Xd_d", "Xdd_d", "q_d", "phi_hat"]),
       index=st.integers(0, 2), bad=bad_float)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_a_non_finite_input_is_refused_and_changes_nothing(alg, field, index, bad):
    c, x = _warm(alg)
    before = _state(c)
    ref = x["ref"]
    args = dict(q=x["q"].copy(), qd=x["qd"].copy(), F_e=x["F_e"].copy(), phi_hat=x["phi_hat"].copy())
    refd = dict(X_d=ref.X_d.copy(), Xd_d=ref.Xd_d.copy(), Xdd_d=ref.Xdd_d.copy(), q_d=ref.q_d.copy())
    target = args.get(field) if field in args else refd[field]
    target[index % len(target)] = bad
    with pytest.raises(ValueError):
        c.step(args["q"], args["qd"], args["F_e"], Reference(**refd), phi_hat=args["phi_hat"])
    for a, b in zip(before, _state(c)):
        np.testing.assert_array_equal(a, b)
    # and the next good sample gives exactly what an untouched twin gives
    twin, _ = _warm(alg)
    tau = c.step(x["q"], x["qd"], x["F_e"], x["ref"], phi_hat=x["phi_hat"])
    tau_twin = twin.step(x["q"], x["qd"], x["F_e"], x["ref"], phi_hat=x["phi_hat"])
    np.testing.assert_array_equal(tau, tau_twin)


@pytest.mark.parametrize("alg", ALGS)
@given(n=st.sampled_from([0, 1, 2, 4]))
@settings(max_examples=8, deadline=None)
def test_a_wrong_length_is_refused(alg, n):
    c, x = _warm(alg)
    with pytest.raises(ValueError, match="elements"):
        c.step(np.zeros(n) if n != 3 else np.zeros(4), x["qd"], x["F_e"], x["ref"], phi_hat=x["phi_hat"])


@pytest.mark.parametrize("alg", ALGS)
@given(dq=st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3),
       qd=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
       F=st.lists(st.floats(-20, 20), min_size=2, max_size=2),
       dX=st.lists(st.floats(-0.05, 0.05), min_size=2, max_size=2),
       phi=st.lists(st.floats(-20, 20), min_size=2, max_size=2))
@settings(max_examples=40, deadline=None)
def test_any_good_sample_gives_a_finite_command(alg, dq, qd, F, dX, phi):
    c, x = _warm(alg)
    q = Q0 + np.array(dq)
    ref = Reference(x["ref"].X_d + np.array(dX), np.zeros(2), np.zeros(2), Q0)
    tau = c.step(q, np.array(qd), np.array(F), ref, phi_hat=np.array(phi))
    assert tau.shape == (3,) and np.all(np.isfinite(tau))


@given(field=st.sampled_from(["q", "qd", "tau"]), index=st.integers(0, 2), bad=bad_float)
@settings(max_examples=30, deadline=None)
def test_observer_refuses_bad_samples_without_changing(field, index, bad):
    obs = make_observer(CFG)
    q, qd = Q0.copy(), np.zeros(3)
    for _ in range(3):
        obs.step(q, qd, np.zeros(2))
        obs.command(np.array([0.5, -0.2, 0.1]))
    before = obs.state.copy()
    vals = {"q": q.copy(), "qd": qd.copy(), "tau": np.array([0.5, -0.2, 0.1])}
    vals[field][index] = bad
    with pytest.raises(ValueError):
        if field == "tau":
            obs.command(vals["tau"])
        else:
            obs.step(vals["q"], vals["qd"], np.zeros(2))
    np.testing.assert_array_equal(before, obs.state)
