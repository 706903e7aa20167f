"""Sliding-mode controllers of chapter 4: the one law against the printed laws, closed loops
on the MIMO example (3.28)/(3.29), reaching, anti-windup, limits, gain scheduling, config."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.controller import (
    Array,
    DisturbanceEstimate,
    DisturbanceObserver,
    InputLimits,
    Reference,
)
from autopilot.linear_model import LinearModel, discretise
from autopilot.smc import (
    Approach1SMC,
    Approach2SMC,
    SlidingModeController,
    SlidingModeLaw,
    SlidingSurface,
    SMCConfig,
    StandardSMC,
    SwitchedGainSMC,
    Switching,
    sat,
    sgn,
    tanh_sat,
)
from hil.config import ConfigError, from_mapping

# MIMO example (3.28) and its faulty system matrix (3.29).
A_MIMO = np.array([[-2.0, 0.1], [2.0, 3.0]])
B_MIMO = np.array([[5.0, 0.0], [0.0, 1.0]])
A_FAULT = np.array([[6.0, 10.0], [20.0, 5.0]])
MIMO = LinearModel(A=A_MIMO, B=B_MIMO)
# Pneumatic servo (4.18) in companion form, x = [position, velocity].
SERVO = LinearModel(A=[[0.0, 1.0], [-4.33, -3.13]], B=[[0.0], [4.33]])

DT = 1e-3
finite = st.floats(-50.0, 50.0, allow_nan=False)
vec2 = st.tuples(finite, finite).map(np.array)
positive = st.floats(0.01, 20.0)


class KnownRf(DisturbanceObserver):
    """Test observer: returns the Rf and verdict the test sets, and records its calls."""

    def __init__(self, n: int = 2) -> None:
        self.rf = np.zeros(n)
        self.detected = False
        self.calls: list[tuple[Array, Array, Array | None]] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def update(
        self, y: Array, u_prev: Array, known_prev: Array | None = None
    ) -> DisturbanceEstimate:
        self.calls.append((np.copy(y), np.copy(u_prev), known_prev))
        return DisturbanceEstimate(Rf=self.rf.copy(), residual=np.zeros(2), detected=self.detected)


def sine_ref(t: float) -> Reference:
    return Reference(
        x_d=np.array([np.sin(2 * t), np.cos(2 * t)]),
        xdot_d=np.array([2 * np.cos(2 * t), -2 * np.sin(2 * t)]),
    )


def simulate(
    ctrl: SlidingModeController,
    t_end: float,
    x0: Array,
    ref: Callable[[float], Reference],
    fault: tuple[float, float] | None = None,
    observer: KnownRf | None = None,
    disturbance: Callable[[float], Array] | None = None,
) -> tuple[Array, Array, Array, list[dict[str, float]]]:
    """Closed loop on the true MIMO plant, exact ZOH at DT (the command is held).

    Inside ``fault`` the plant runs (3.29); the observer then reports the true Rf =
    (A_fault - A) x. ``disturbance`` (state-derivative units) is held over each sample.
    Returns times, tracking errors, commands, telemetry.
    """
    nominal, faulty = discretise(MIMO, DT), discretise(MIMO.with_A(A_FAULT), DT)
    x = np.asarray(x0, dtype=float)
    n_steps = round(t_end / DT)
    errors, commands, telemetry = [], [], []
    for i in range(n_steps):
        t = i * DT
        in_fault = fault is not None and fault[0] <= t < fault[1]
        if observer is not None:
            observer.rf = (A_FAULT - A_MIMO) @ x if in_fault else np.zeros(2)
            observer.detected = in_fault
        r = ref(t)
        out = ctrl.step(x, r)
        errors.append(x - r.x_d)
        commands.append(out.u)
        telemetry.append(out.telemetry)
        plant = faulty if in_fault else nominal
        x = plant.Ad @ x + plant.Bd @ out.u
        if disturbance is not None:
            x = x + plant.Gd @ disturbance(t)
    return np.arange(n_steps) * DT, np.array(errors), np.array(commands), telemetry


# --------------------------------------------------------------------------- switching


def test_switching_functions() -> None:
    s = np.array([-2.0, -0.01, 0.0, 0.02, 3.0])
    np.testing.assert_array_equal(sgn(s), [-1.0, -1.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(sat(s, 0.04), [-1.0, -0.25, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(tanh_sat(np.array([0.1]), 0.1), [0.7615941559557649])
    per_surface_phi = Switching("sat", np.array([0.1, 1.0]))
    np.testing.assert_allclose(per_surface_phi(np.array([0.05, 0.5])), [0.5, 0.5])
    assert Switching("sign")(np.array([0.0]))[0] == 0.0


@pytest.mark.parametrize("phi", [0.0, -0.05, float("nan"), [0.1, -1.0]])
def test_switching_rejects_bad_phi(phi: object) -> None:
    with pytest.raises(ValueError, match="phi must be positive"):
        Switching("sat", phi)


def test_switching_rejects_unknown_kind() -> None:
    with pytest.raises(ValueError, match="switching kind"):
        Switching("relay")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- surface


def test_surface_integrates_sigma_by_sample_time() -> None:
    surf = SlidingSurface(np.eye(2), np.array([10.0, 4.0]), dt=0.01)
    e = np.array([0.2, -0.5])
    for _ in range(5):
        s = surf.advance(e)
    # Five samples span four intervals of 0.01 s.
    np.testing.assert_allclose(surf.sigma, 0.04 * e)
    np.testing.assert_allclose(s, e + np.array([10.0, 4.0]) * 0.04 * e)
    surf.reset()
    np.testing.assert_array_equal(surf.sigma, [0.0, 0.0])


def test_siso_surface_is_4_7() -> None:
    surf = SlidingSurface(np.array([[3.0, 1.0]]), np.array([0.0]), dt=0.01)
    s = surf.advance(np.array([0.5, -2.0]))
    assert s == pytest.approx([3.0 * 0.5 - 2.0])


def test_windup_directions_follow_G_inverse() -> None:
    # G = B = [[1, 2], [0, 1]], G^-1 = [[1, -2], [0, 1]]; with Lambda = I, du/dsigma = -G^-1.
    model = LinearModel(A=np.zeros((2, 2)), B=[[1.0, 2.0], [0.0, 1.0]])
    law = SlidingModeLaw(model, SlidingSurface(np.eye(2), np.ones(2), 0.01))
    up, down = law.windup_directions(np.array([1.0, 0.0]))  # input 0 above its upper limit
    np.testing.assert_array_equal(up, [False, True])
    np.testing.assert_array_equal(down, [True, False])
    up, down = law.windup_directions(np.array([0.0, -1.0]))  # input 1 below its lower limit
    np.testing.assert_array_equal(up, [False, True])
    np.testing.assert_array_equal(down, [False, False])


# --------------------------------------------------------------------------- printed laws


@settings(max_examples=60, deadline=None)
@given(x=vec2, xd=finite, xd_dot=finite, xd_ddot=finite, lam=positive, k=positive)
def test_law_reduces_to_4_21_for_the_servo(
    x: Array, xd: float, xd_dot: float, xd_ddot: float, lam: float, k: float
) -> None:
    cfg = SMCConfig(surface=((lam, 1.0),), lambda_diag=0.0, switching="sign", k_nom=4.33 * k)
    ctrl = StandardSMC(SERVO, DT, cfg)
    out = ctrl.step(x, Reference(np.array([xd, xd_dot]), np.array([xd_dot, xd_ddot])))
    x_err, v_err = x[0] - xd, x[1] - xd_dot
    # (4.21) as printed: its k sits outside the 1/4.33 (our k = 4.33 x printed k).
    printed = (3.13 * x[1] + 4.33 * x[0] + xd_ddot - lam * v_err) / 4.33 - k * np.sign(
        v_err + lam * x_err
    )
    assert out.u[0] == pytest.approx(printed, rel=1e-9, abs=1e-9)
    assert out.telemetry["s_0"] == pytest.approx(v_err + lam * x_err, rel=1e-12, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(x=vec2, xd=vec2, xd_dot=vec2, w=finite, lam=positive, k1=positive, k2=positive)
def test_law_reduces_to_4_33_and_5_7_with_identity_surface(
    x: Array, xd: Array, xd_dot: Array, w: float, lam: float, k1: float, k2: float
) -> None:
    F = np.array([[0.4], [-1.5]])
    model = LinearModel(A=A_MIMO, B=B_MIMO, F=F)
    cfg = SMCConfig(lambda_diag=lam, switching="sign", k_nom=(k1, k2))
    out = StandardSMC(model, DT, cfg).step(x, Reference(xd, xd_dot), np.array([w]))
    x_err = x - xd  # first sample: sigma = 0, so s = x_tilde
    u_hat = np.linalg.solve(B_MIMO, -A_MIMO @ x - F[:, 0] * w + xd_dot - lam * x_err)
    printed = u_hat - np.linalg.solve(B_MIMO, np.array([k1, k2]) * np.sign(x_err))
    np.testing.assert_allclose(out.u, printed, rtol=1e-9, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(x=vec2, xd=vec2, xd_dot=vec2, rf=vec2, lam=positive, k=positive, phi=positive)
def test_approach2_reduces_to_4_41_4_42(
    x: Array, xd: Array, xd_dot: Array, rf: Array, lam: float, k: float, phi: float
) -> None:
    obs = KnownRf()
    obs.rf, obs.detected = rf, True
    cfg = SMCConfig(lambda_diag=lam, switching="sat", phi=phi, k_nom=k)
    out = Approach2SMC(MIMO, DT, obs, cfg).step(x, Reference(xd, xd_dot))
    x_err = x - xd
    u_eq = np.linalg.solve(B_MIMO, -A_MIMO @ x - rf + xd_dot - lam * x_err)
    printed = u_eq - np.linalg.solve(B_MIMO, k * np.clip(x_err / phi, -1, 1))
    np.testing.assert_allclose(out.u, printed, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose([out.telemetry["rf_0"], out.telemetry["rf_1"]], rf)


@settings(max_examples=40, deadline=None)
@given(x=vec2, xd=vec2, xd_dot=vec2, rf=vec2)
def test_approach2_without_detection_is_the_standard_smc(
    x: Array, xd: Array, xd_dot: Array, rf: Array
) -> None:
    obs = KnownRf()
    obs.rf = rf  # an estimate, but no fault flagged: "on_detection" ignores it
    ref = Reference(xd, xd_dot)
    u2 = Approach2SMC(MIMO, DT, obs).step(x, ref).u
    np.testing.assert_allclose(u2, StandardSMC(MIMO, DT).step(x, ref).u, rtol=1e-12, atol=1e-12)
    always = Approach2SMC(MIMO, DT, obs, SMCConfig(reconfigure="always")).step(x, ref).u
    np.testing.assert_allclose(B_MIMO @ (always - u2), -rf, rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------- closed loops


def test_standard_smc_tracks_a_sinusoid_on_3_28() -> None:
    cfg = SMCConfig(lambda_diag=10.0, switching="sat", phi=0.05, k_nom=1.0)
    t, err, _, tele = simulate(StandardSMC(MIMO, DT, cfg), 3.0, np.array([0.1, 0.9]), sine_ref)
    assert np.abs(err[0]).max() == pytest.approx(0.1)
    assert np.abs(err[t >= 1.5]).max() < 1e-3
    assert max(abs(tl["s_0"]) for tl in tele[1500:]) < 0.05


def test_approach2_keeps_the_error_far_below_standard_under_fault_3_29() -> None:
    cfg = SMCConfig(lambda_diag=10.0, switching="sat", phi=0.05, k_nom=1.0)
    x0, window = np.array([0.1, 0.9]), (1.25, 1.75)
    t, err_std, *_ = simulate(StandardSMC(MIMO, DT, cfg), 2.5, x0, sine_ref, fault=window)
    obs = KnownRf()
    t, err_a2, _, tele = simulate(
        Approach2SMC(MIMO, DT, obs, cfg), 2.5, x0, sine_ref, fault=window, observer=obs
    )
    late = t >= 1.25
    assert np.abs(err_std[late]).max() > 1.0  # the fault wrecks the standard SMC
    assert np.abs(err_a2[late]).max() < 0.01 * np.abs(err_std[late]).max()
    assert np.abs(err_a2[late]).max() < 5e-3
    faults = np.array([tl["fault"] for tl in tele])
    assert faults[(t >= 1.25) & (t < 1.75)].all() and not faults[t >= 1.75].any()


@pytest.mark.parametrize(("margin", "reaches"), [(0.5, True), (-0.6, False)])
def test_reaching_condition(margin: float, reaches: bool) -> None:
    """k >= |d| + eta: s reaches the boundary layer within |s0|/eta and stays in it."""

    def d(t: float) -> Array:
        return np.array([0.8 * np.sin(5 * t), -0.5 + 0.3 * np.cos(3 * t)])

    bound = np.array([0.8, 0.8])
    phi = 0.05
    cfg = SMCConfig(lambda_diag=10.0, switching="sat", phi=phi, k_nom=tuple(bound + margin))
    x0 = np.array([1.0, -1.0])  # s0 = x0 for the set point 0
    t, _, _, tele = simulate(
        StandardSMC(MIMO, DT, cfg), 4.0, x0, lambda _: Reference.hold(np.zeros(2)), disturbance=d
    )
    s = np.array([[tl["s_0"], tl["s_1"]] for tl in tele])
    inside = np.abs(s) <= phi
    for i in range(2):
        first = int(np.argmax(inside[:, i])) if inside[:, i].any() else len(t)
        stays = inside[first:, i].all()
        if reaches:
            assert t[first] <= abs(x0[i]) / margin
            assert stays
        else:
            assert first == len(t) or not stays


def test_anti_windup_stops_sigma_while_saturated() -> None:
    """Unreachable set point with tight limits for 2 s, then a reachable one."""
    model = LinearModel(A=np.diag([-1.0, -2.0]), B=np.eye(2))
    plant = discretise(model, DT)
    limits = InputLimits.symmetric(1.0, 2)
    results = {}
    for aw in (True, False):
        cfg = SMCConfig(lambda_diag=2.0, k_nom=1.0, phi=0.05, anti_windup=aw)
        ctrl = StandardSMC(model, DT, cfg, limits)
        x, errors = np.zeros(2), []
        for i in range(5000):
            x_d = np.array([5.0, 5.0]) if i < 2000 else np.array([0.5, 0.25])
            out = ctrl.step(x, Reference.hold(x_d))
            if i == 1999:
                sigma_saturated = ctrl.sigma
                assert out.telemetry["sat_0"] == 1.0 and out.telemetry["sat_1"] == 1.0
            errors.append(x - x_d)
            x = plant.Ad @ x + plant.Bd @ out.u
        results[aw] = (sigma_saturated, np.abs(np.array(errors[3000:])).max())
    np.testing.assert_allclose(results[True][0], 0.0, atol=1e-12)
    assert np.all(results[False][0] < -5.0)  # ~ -4.5 per second of saturation
    assert results[True][1] < 0.05 < 0.2 < results[False][1]


@settings(max_examples=80, deadline=None)
@given(
    x=vec2,
    x_next=vec2,
    xd=vec2,
    lo=st.tuples(st.floats(-3.0, 0.0), st.floats(-3.0, 0.0)),
    width=st.tuples(st.floats(0.0, 4.0), st.floats(0.0, 4.0)),
    kind=st.sampled_from(["sign", "sat", "tanh"]),
)
def test_limits_never_exceeded(
    x: Array, x_next: Array, xd: Array, lo: tuple, width: tuple, kind: str
) -> None:
    lower = np.array(lo)
    limits = InputLimits(lower=lower, upper=lower + np.array(width))
    obs = KnownRf()
    obs.rf, obs.detected = np.array([30.0, -30.0]), True
    cfg = SMCConfig(switching=kind, k_nom=5.0)  # type: ignore[arg-type]
    for ctrl in (StandardSMC(MIMO, DT, cfg, limits), Approach2SMC(MIMO, DT, obs, cfg, limits)):
        for state in (x, x_next):
            out = ctrl.step(state, Reference.hold(xd))
            assert np.all(out.u >= limits.lower) and np.all(out.u <= limits.upper)
            for i in range(2):
                if out.telemetry[f"sat_{i}"]:
                    assert out.u[i] in (limits.lower[i], limits.upper[i])


# --------------------------------------------------------------------------- scheduling


def test_switched_gain_follows_a_callable_detector() -> None:
    flag = {"fault": False}
    cfg = SMCConfig(k_nom=(6.0, 2.0), k_fault=(20.0, 9.0), switching="sign")
    ctrl = SwitchedGainSMC(MIMO, DT, lambda x, u, w: flag["fault"], cfg)
    x, ref = np.array([0.3, -0.2]), Reference.hold(np.zeros(2))
    gains = []
    for fault in (False, True, True, False):
        flag["fault"] = fault
        tele = ctrl.step(x, ref).telemetry
        gains.append((tele["k_0"], tele["k_1"], tele["fault"]))
    assert gains == [(6.0, 2.0, 0.0), (20.0, 9.0, 1.0), (20.0, 9.0, 1.0), (6.0, 2.0, 0.0)]


def test_switched_gain_with_an_observer_changes_the_command_by_the_gain_step() -> None:
    obs = KnownRf()
    cfg = SMCConfig(k_nom=1.0, k_fault=4.0, switching="sign", lambda_diag=0.0)
    ctrl = SwitchedGainSMC(MIMO, DT, obs, cfg)
    x, ref = np.array([0.3, -0.2]), Reference.hold(np.zeros(2))
    u_nom = ctrl.step(x, ref).u
    obs.detected = True
    u_fault = ctrl.step(x, ref).u
    # Lambda = 0: only the corrective term changes, by B^-1 (k_nom - k_fault) sgn(s).
    np.testing.assert_allclose(B_MIMO @ (u_fault - u_nom), -3.0 * np.sign(x))
    ctrl.reset()
    assert obs.resets == 2  # once at construction, once now


def test_approach1_gain_is_abs_rf_plus_eta_only_when_flagged() -> None:
    obs = KnownRf()
    obs.rf = np.array([-3.0, 0.5])
    cfg = SMCConfig(eta=(0.2, 0.3))
    ctrl = Approach1SMC(MIMO, DT, obs, cfg)
    x, ref = np.array([0.3, -0.2]), Reference.hold(np.zeros(2))
    tele = ctrl.step(x, ref).telemetry
    assert (tele["k_0"], tele["k_1"], tele["fault"]) == (0.2, 0.3, 0.0)
    assert (tele["rf_0"], tele["rf_1"]) == (0.0, 0.0)
    obs.detected = True
    out = ctrl.step(x, ref)
    assert out.telemetry["k_0"] == pytest.approx(3.2)
    assert out.telemetry["k_1"] == pytest.approx(0.8)
    assert out.telemetry["fault"] == 1.0
    # Rf stays out of the equivalent control: same u as a standard SMC with k = |Rf| + eta.
    std = StandardSMC(MIMO, DT, SMCConfig(k_nom=(3.2, 0.8)))
    std.step(x, ref)
    np.testing.assert_allclose(out.u, std.step(x, ref).u, rtol=1e-12)


def test_observer_is_updated_first_with_the_previous_command_and_known_input() -> None:
    model = LinearModel(A=A_MIMO, B=B_MIMO, F=[[0.4], [-1.5]])
    obs = KnownRf()
    ctrl = Approach2SMC(model, DT, obs)
    ref = Reference.hold(np.zeros(2))
    states = [np.array([0.1, 0.2]), np.array([0.3, -0.1]), np.array([-0.2, 0.4])]
    knowns = [np.array([1.0]), np.array([2.0]), np.array([3.0])]
    commands = [ctrl.step(x, ref, w).u for x, w in zip(states, knowns, strict=True)]
    seen_y = [c[0] for c in obs.calls]
    seen_u = [c[1] for c in obs.calls]
    seen_w = [c[2] for c in obs.calls]
    np.testing.assert_array_equal(np.array(seen_y), np.array(states))
    np.testing.assert_array_equal(seen_u[0], [0.0, 0.0])
    np.testing.assert_array_equal(seen_u[1], commands[0])
    np.testing.assert_array_equal(seen_u[2], commands[1])
    assert [float(w[0]) for w in seen_w] == [1.0, 1.0, 2.0]


# --------------------------------------------------------------------------- configuration


def test_config_loads_from_a_toml_table() -> None:
    cfg = from_mapping(
        SMCConfig,
        {"lambda_diag": [10, 5], "switching": "tanh", "phi": 0.1, "k_nom": [1, 2], "eta": 0.5},
    )
    assert cfg.lambda_diag == (10.0, 5.0) and cfg.k_nom == (1.0, 2.0) and cfg.switching == "tanh"
    ctrl = StandardSMC(MIMO, DT, cfg)
    np.testing.assert_array_equal(np.diag(ctrl.surface.Lambda), [10.0, 5.0])
    with pytest.raises(ConfigError, match="phi must be positive"):
        from_mapping(SMCConfig, {"phi": -0.05})
    with pytest.raises(ConfigError, match="unknown key"):
        from_mapping(SMCConfig, {"lamda_diag": 3})
    with pytest.raises(ConfigError, match="switching"):
        from_mapping(SMCConfig, {"switching": "relay"})


@pytest.mark.parametrize(
    ("config", "match"),
    [
        (SMCConfig(surface=((1.0, 0.0),), lambda_diag=0.0), "must be square"),
        (SMCConfig(surface=((1.0, 0.0), (2.0, 0.0))), "singular"),
        (SMCConfig(surface=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))), "columns"),
        (SMCConfig(lambda_diag=(1.0, 2.0, 3.0)), "lambda_diag must be a number or 2"),
        (SMCConfig(k_nom=(1.0, 2.0, 3.0)), "k_nom must be a number or 2 numbers"),
        (SMCConfig(phi=(0.1, 0.1, 0.1)), "phi must be a number or 2 numbers"),
    ],
)
def test_invalid_design_is_rejected(config: SMCConfig, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        StandardSMC(MIMO, DT, config)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"phi": -0.05}, "phi must be positive"),
        ({"k_nom": -1.0}, "k_nom must be non-negative"),
        ({"eta": 0.0}, "eta must be positive"),
        ({"lambda_diag": (1.0, -2.0)}, "lambda_diag must be non-negative"),
        ({"surface": ((1.0, 0.0), (1.0,))}, "same length"),
    ],
)
def test_invalid_config_values_are_rejected(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SMCConfig(**kwargs)


def test_invalid_runtime_inputs_are_rejected() -> None:
    with pytest.raises(ValueError, match="sample time"):
        StandardSMC(MIMO, 0.0)
    with pytest.raises(ValueError, match="input limits must have 2"):
        StandardSMC(MIMO, DT, limits=InputLimits.symmetric(1.0, 3))
    ctrl = StandardSMC(MIMO, DT)
    with pytest.raises(ValueError, match=r"state x must have shape \(2,\)"):
        ctrl.step(np.zeros(3), Reference.hold(np.zeros(2)))
    with pytest.raises(ValueError, match="no known inputs"):
        ctrl.step(np.zeros(2), Reference.hold(np.zeros(2)), np.array([1.0]))
    with_f = StandardSMC(LinearModel(A=A_MIMO, B=B_MIMO, F=[[1.0], [0.0]]), DT)
    with pytest.raises(ValueError, match="known input must have shape"):
        with_f.step(np.zeros(2), Reference.hold(np.zeros(2)))
    obs = KnownRf(n=3)
    with pytest.raises(ValueError, match="observer returned Rf of shape"):
        Approach2SMC(MIMO, DT, obs).step(np.zeros(2), Reference.hold(np.zeros(2)))


@settings(max_examples=300, deadline=None)
@given(
    g=st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4),
    c=st.lists(st.floats(-5.0, 5.0), min_size=2, max_size=2),
    w=st.lists(st.floats(0.1, 10.0), min_size=2, max_size=2),
)
def test_two_input_allocation_matches_bounded_least_squares(
    g: list[float], c: list[float], w: list[float]
) -> None:
    from scipy.optimize import lsq_linear

    from autopilot.smc import Allocator

    G = np.array(g).reshape(2, 2)
    if abs(g[0] * g[3] - g[1] * g[2]) < 1e-2:  # det by hand: numpy's warns on singular G
        return  # the law needs an invertible S B
    limits = InputLimits.symmetric(1.0, 2)
    u = Allocator(G, limits, np.array(w))(np.array(c))
    M = np.diag(w) @ G
    ref = lsq_linear(M, M @ np.array(c), bounds=(limits.lower, limits.upper), tol=1e-12).x

    def cost(v: np.ndarray) -> float:
        return float(np.sum((M @ (v - np.array(c))) ** 2))

    assert np.all(np.abs(u) <= 1.0 + 1e-12)
    assert cost(u) <= cost(ref) + 1e-9 * (1.0 + cost(ref))


def test_allocation_of_three_inputs_beats_clipping_each_input() -> None:
    """More than two inputs go through lsq_linear: in the box, and never worse on the
    weighted s' error than clipping each input on its own."""
    from autopilot.smc import Allocator

    rng = np.random.default_rng(3)
    limits = InputLimits.symmetric(1.0, 3)
    for _ in range(20):
        G = rng.normal(size=(3, 3)) + 2.0 * np.eye(3)
        w = rng.uniform(0.5, 2.0, 3)
        c = rng.normal(0.0, 3.0, 3)
        u = Allocator(G, limits, w)(c)
        M = np.diag(w) @ G

        def cost(v: np.ndarray, M: np.ndarray = M, c: np.ndarray = c) -> float:
            return float(np.sum((M @ (v - c)) ** 2))

        assert np.all(np.abs(u) <= 1.0 + 1e-12)
        assert cost(u) <= cost(limits.clip(c)) + 1e-9
