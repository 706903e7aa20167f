"""Sliding-mode controllers of chapter 4: the one law against the printed laws, closed loops
on the MIMO example (3.28)/(3.29), reaching, anti-windup, limits, gain scheduling, config."""

from __future__ import annotations

from collections.abc import Callable
from itertools import product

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
        self.level = float("nan")
        self.calls: list[tuple[Array, Array, Array | None]] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def update(
        self, y: Array, u_prev: Array, known_prev: Array | None = None
    ) -> DisturbanceEstimate:
        self.calls.append((np.copy(y), np.copy(u_prev), known_prev))
        return DisturbanceEstimate(
            Rf=self.rf.copy(), residual=np.zeros(2), detected=self.detected, level=self.level
        )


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


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_anti_windup_stops_sigma_while_saturated(sign: float) -> None:
    """Unreachable set point with tight limits for 2 s, then a reachable one (above the
    start, so sigma would wind down, and below it, so it would wind up)."""
    model = LinearModel(A=np.diag([-1.0, -2.0]), B=np.eye(2))
    plant = discretise(model, DT)
    limits = InputLimits.symmetric(1.0, 2)
    results = {}
    for aw in (True, False):
        cfg = SMCConfig(lambda_diag=2.0, k_nom=1.0, phi=0.05, anti_windup=aw)
        ctrl = StandardSMC(model, DT, cfg, limits)
        x, errors = np.zeros(2), []
        for i in range(5000):
            x_d = sign * (np.array([5.0, 5.0]) if i < 2000 else np.array([0.5, 0.25]))
            out = ctrl.step(x, Reference.hold(x_d))
            if i == 1999:
                sigma_saturated = ctrl.sigma
                assert out.telemetry["sat_0"] == 1.0 and out.telemetry["sat_1"] == 1.0
            errors.append(x - x_d)
            x = plant.Ad @ x + plant.Bd @ out.u
        results[aw] = (sigma_saturated, np.abs(np.array(errors[3000:])).max())
    np.testing.assert_allclose(results[True][0], 0.0, atol=1e-12)
    assert np.all(sign * results[False][0] < -5.0)  # ~ 4.5 per second of saturation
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


@pytest.mark.parametrize("cls", [Approach1SMC, Approach2SMC, SwitchedGainSMC])
def test_observer_is_updated_first_with_the_previous_command_and_known_input(
    cls: type[SlidingModeController],
) -> None:
    model = LinearModel(A=A_MIMO, B=B_MIMO, F=[[0.4], [-1.5]])
    obs = KnownRf()
    ctrl = cls(model, DT, obs)  # type: ignore[call-arg]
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


# --------------------------------------------------------------------------- the law's parts


def test_switching_kinds_on_arrays_and_on_floats() -> None:
    s = np.array([0.5, -0.02])
    # sgn (4.12) is +-1 away from 0, whatever phi (sat(s/1) would give 0.5 and -0.02)
    np.testing.assert_array_equal(Switching("sign", 1.0)(s), [1.0, -1.0])
    np.testing.assert_allclose(Switching("tanh", 0.1)(s), [np.tanh(5.0), np.tanh(-0.2)])
    # one phi shared by every surface
    assert Switching("sat", 0.1).floats([0.05, -0.5]) == pytest.approx([0.5, -1.0])
    tanh_floats = Switching("tanh", 0.1).floats([0.05, -0.5])
    assert tanh_floats == pytest.approx([np.tanh(0.5), np.tanh(-5.0)])


def test_blocked_sigma_increments_are_dropped_by_their_sign() -> None:
    surf = SlidingSurface(np.eye(2), np.zeros(2), dt=0.1)
    surf.advance(np.array([1.0, 1.0]))
    # trapezoid step 0.05 (1 + 1) = 0.1 on both; sigma_0 may not grow
    surf.advance(np.array([1.0, 1.0]), block_up=np.array([True, False]))
    np.testing.assert_allclose(surf.sigma, [0.0, 0.1])
    surf.advance(np.array([-1.0, -1.0]))  # step 0.05 (1 - 1) = 0
    # step -0.1 on both; sigma_1 may not shrink, and block_up does not stop a decrease
    both = np.array([True, True])
    surf.advance(np.array([-1.0, -1.0]), block_up=both, block_down=np.array([False, True]))
    np.testing.assert_allclose(surf.sigma, [-0.1, 0.1])


def test_measured_integral_replaces_the_integration_of_sigma() -> None:
    surf = SlidingSurface(np.array([[2.0, 1.0]]), np.array([0.5]), dt=0.1)
    # s = S x_tilde + Lambda sigma = 2 (0.3) - 0.4 + 0.5 (1.2) = 0.8
    assert surf.hold_measured(np.array([0.3, -0.4]), np.array([1.2])) == pytest.approx([0.8])
    np.testing.assert_array_equal(surf.sigma, [1.2])
    # integration resumes from the held sigma and the held e = 0.2 (trapezoid):
    # sigma = 1.2 + 0.05 (0.2 + 0.2) = 1.22, s = 0.2 + 0.5 (1.22)
    assert surf.advance(np.array([0.1, 0.0])) == pytest.approx([0.81])
    assert surf.sigma == pytest.approx([1.22])


def test_law_command_with_a_known_input_and_a_measured_sigma_rate() -> None:
    F = np.array([[0.4], [-1.5]])
    lam = np.array([2.0, 3.0])
    law = SlidingModeLaw(LinearModel(A=A_MIMO, B=B_MIMO, F=F), SlidingSurface(np.eye(2), lam, DT))
    x, xd, xd_dot = np.array([0.3, -0.2]), np.array([0.1, 0.4]), np.array([0.5, -0.6])
    w, rf = np.array([2.0]), np.array([0.7, -0.3])
    k, switched, rate = np.array([1.5, 0.5]), np.array([0.2, -1.0]), np.array([0.05, -0.08])
    ref = Reference(xd, xd_dot)
    # S = I, G = B: u = B^-1 [xdot_d - A x - F w - Rf - Lambda sigma' - k switch(s)] (5.14)
    rest = xd_dot - A_MIMO @ x - F[:, 0] * w - rf - k * switched
    np.testing.assert_allclose(
        law.command(x, ref, w, rf, k, switched, rate),
        np.linalg.solve(B_MIMO, rest - lam * rate),
        rtol=1e-12,
    )
    # without a measured sigma' it is its definition, S x_tilde
    np.testing.assert_allclose(
        law.command(x, ref, w, rf, k, switched),
        np.linalg.solve(B_MIMO, rest - lam * (x - xd)),
        rtol=1e-12,
    )


def test_step_with_a_measured_integral() -> None:
    lam, k, phi = np.array([2.0, 3.0]), np.array([1.5, 0.5]), 1.0
    cfg = SMCConfig(lambda_diag=tuple(lam), switching="sat", phi=phi, k_nom=tuple(k))
    ctrl = StandardSMC(MIMO, DT, cfg)
    x, xd = np.array([0.3, -0.2]), np.array([0.1, 0.4])
    sigma, rate = np.array([0.1, -0.05]), np.array([0.05, -0.08])
    out = ctrl.step(x, Reference.hold(xd), measured_integral=(sigma, rate))
    s = (x - xd) + lam * sigma  # (4.26) with the measured sigma
    np.testing.assert_allclose([out.telemetry["s_0"], out.telemetry["s_1"]], s, rtol=1e-12)
    expected = np.linalg.solve(B_MIMO, -A_MIMO @ x - lam * rate - k * np.clip(s / phi, -1, 1))
    np.testing.assert_allclose(out.u, expected, rtol=1e-12)
    np.testing.assert_array_equal(ctrl.sigma, sigma)


def test_a_held_input_is_pinned_and_the_free_one_solves_the_law_in_least_squares() -> None:
    # G = S B = [[1, 2], [0, 1]]: input 1 acts on both surfaces.
    model = LinearModel(A=A_MIMO, B=[[1.0, 2.0], [0.0, 1.0]])
    # Lambda = 0: sigma leaves the law, so every tick at x asks the same u
    cfg = SMCConfig(lambda_diag=0.0, k_nom=0.5, phi=1.0)
    x, ref = np.array([0.2, -0.1]), Reference.hold(np.zeros(2))
    c = StandardSMC(model, DT, cfg).step(x, ref).u  # the law's u, unlimited
    limits = InputLimits(lower=np.array([-3.0, -0.5]), upper=np.array([3.0, 0.5]))
    for held, pinned in ((0.3, 0.3), (0.9, 0.5)):  # 0.9 is beyond the limit: pinned at 0.5
        ctrl = StandardSMC(model, DT, cfg, limits)
        ctrl.hold_inputs({1: held})
        assert ctrl.held_inputs == {1: held}
        out = ctrl.step(x, ref)
        # G u = G c with u_1 = v: (u_0 + 2 v - c_0 - 2 c_1)^2 + (v - c_1)^2 is least
        # (unit weights) at u_0 = c_0 + 2 (c_1 - v)
        u0 = c[0] + 2.0 * (c[1] - pinned)
        assert abs(u0) < 3.0  # inside its range: the box does not act on it
        np.testing.assert_allclose(out.u, [u0, pinned], rtol=1e-12, atol=1e-15)
        assert out.telemetry["sat_1"] == 0.0  # pinned, not saturated
    ctrl.hold_inputs({0: -0.2})
    out = ctrl.step(x, ref)
    # u_0 = v: (v - c_0 + 2 (u_1 - c_1))^2 + (u_1 - c_1)^2 is least at
    # u_1 = c_1 - 2 (v - c_0) / 5
    np.testing.assert_allclose(out.u, [-0.2, c[1] - 2.0 * (-0.2 - c[0]) / 5.0], rtol=1e-12)
    ctrl.hold_inputs({})
    np.testing.assert_allclose(ctrl.step(x, ref).u, c, rtol=1e-12)


def test_held_inputs_are_checked() -> None:
    unlimited = StandardSMC(MIMO, DT)
    unlimited.hold_inputs({})  # nothing held: no limits needed
    with pytest.raises(
        ValueError, match=r"^holding inputs needs input limits \(the allocation's box\)$"
    ):
        unlimited.hold_inputs({0: 0.1})
    ctrl = StandardSMC(MIMO, DT, limits=InputLimits.symmetric(1.0, 2))
    ctrl.hold_inputs({0: 0.1})
    for bad in (-1, 2):
        with pytest.raises(ValueError, match=f"no input {bad}: the model has 2"):
            ctrl.hold_inputs({bad: 0.0})


def _box_lsq_by_active_sets(M: Array, c: Array, lo: Array, hi: Array) -> Array:
    """min |M (u - c)| over lo <= u <= hi by trying every active set (test-side: each
    input at its lower bound, its upper bound or free, the free ones by least squares)."""
    n = len(c)
    best, best_cost = None, np.inf
    for pattern in product((0, 1, 2), repeat=n):
        u = np.where(np.array(pattern) == 0, lo, hi).astype(float)
        free = [i for i in range(n) if pattern[i] == 2]
        if free:
            fixed = [i for i in range(n) if pattern[i] != 2]
            rhs = M @ c - M[:, fixed] @ u[fixed]
            u[free] = np.linalg.lstsq(M[:, free], rhs, rcond=None)[0]
        if np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12):
            cost = float(np.sum((M @ (u - c)) ** 2))
            if cost < best_cost:
                best, best_cost = u, cost
    assert best is not None
    return best


def test_three_input_allocation_is_the_bounded_least_squares() -> None:
    from autopilot.smc import Allocator

    G = np.array([[2.0, 0.5, 0.0], [0.0, 1.0, 0.3], [0.2, 0.0, 1.5]])
    w = np.array([1.0, 2.0, 0.5])
    M = np.diag(w) @ G
    limits = InputLimits(lower=np.array([-1.0, -0.5, -1.0]), upper=np.array([1.0, 0.5, 0.2]))
    alloc = Allocator(G, limits, w)
    lo, hi = limits.lower, limits.upper
    for c in (np.array([3.0, -2.0, 1.0]), np.array([0.3, 0.9, -0.4])):
        np.testing.assert_allclose(alloc(c), _box_lsq_by_active_sets(M, c, lo, hi), atol=1e-6)
        # input 1 held at 0.4, then beyond its range (pinned at 0.5)
        for held, pinned in ((0.4, 0.4), (3.0, 0.5)):
            lo_h, hi_h = lo.copy(), hi.copy()
            lo_h[1] = hi_h[1] = pinned
            np.testing.assert_allclose(
                alloc(c, {1: held}), _box_lsq_by_active_sets(M, c, lo_h, hi_h), atol=1e-6
            )
    np.testing.assert_allclose(alloc(c, {0: 0.1, 1: -2.0, 2: 0.5}), [0.1, -0.5, 0.2])


def test_two_input_allocation_with_an_uneven_box_and_a_held_input() -> None:
    from autopilot.smc import Allocator

    G = np.array([[1.0, 2.0], [0.5, 2.0]])
    w = np.array([1.0, 3.0])
    limits = InputLimits(lower=np.array([-1.0, -0.2]), upper=np.array([1.0, 0.5]))
    alloc = Allocator(G, limits, w)
    # inside the box: delivered as wanted (c_0 below lo_1, then above hi_1)
    for c in ([-0.5, 0.0], [0.8, 0.0]):
        np.testing.assert_array_equal(alloc(np.array(c)), c)
    M = np.diag(w) @ G
    Q = M.T @ M
    c = np.array([0.3, 0.6])
    np.testing.assert_allclose(
        alloc(c), _box_lsq_by_active_sets(M, c, limits.lower, limits.upper), atol=1e-9
    )
    # u_0 held at v: d/du_1 of (u - c)^T Q (u - c) = 0 gives u_1 = c_1 - Q_01 (v - c_0) / Q_11
    for held, pinned in ((0.9, 0.9), (4.0, 1.0)):
        u1 = c[1] - Q[0, 1] * (pinned - c[0]) / Q[1, 1]
        assert -0.2 < u1 < 0.5
        np.testing.assert_allclose(alloc(c, {0: held}), [pinned, u1], rtol=1e-12)


def test_switched_gain_detector_sees_the_state_and_the_previous_inputs() -> None:
    model = LinearModel(A=A_MIMO, B=B_MIMO, F=[[0.4], [-1.5]])
    seen: list[tuple[list[float], list[float], list[float]]] = []

    def detector(x: Array, u: Array, w: Array | None) -> bool:
        seen.append((list(x), list(u), list(w)))  # type: ignore[arg-type]
        return False

    limits = InputLimits.symmetric(0.01, 2)
    ctrl = SwitchedGainSMC(model, DT, detector, SMCConfig(k_nom=5.0), limits)
    ref = Reference.hold(np.zeros(2))
    first = ctrl.step(np.array([0.5, -0.4]), ref, np.array([1.0])).u
    np.testing.assert_allclose(np.abs(first), 0.01)  # the limits are the detector's too
    ctrl.step(np.array([0.1, 0.2]), ref, np.array([2.0]))
    assert seen[0] == ([0.5, -0.4], [0.0, 0.0], [1.0])
    assert seen[1] == ([0.1, 0.2], first.tolist(), [1.0])
    with pytest.raises(ValueError, match="detector must be a DisturbanceObserver or a callable"):
        SwitchedGainSMC(MIMO, DT, 3.0)  # type: ignore[arg-type]


def test_observer_level_is_in_the_telemetry() -> None:
    obs = KnownRf()
    obs.level = 0.7
    x, ref = np.zeros(2), Reference.hold(np.zeros(2))
    assert Approach2SMC(MIMO, DT, obs).step(x, ref).telemetry["residual"] == 0.7
    assert "residual" not in StandardSMC(MIMO, DT).step(x, ref).telemetry  # no observer
