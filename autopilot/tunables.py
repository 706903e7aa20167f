"""Every tunable of the autopilot as a MAVLink parameter: name, bounds, unit, config path.

Each ``Tunable`` maps one ArduPilot-style parameter (<= 16 characters) onto a field
of ``AutopilotProcessConfig`` by its path; a change is validated by rebuilding the
whole configuration with ``replace_path``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Final

from autopilot.depth_control import CONTROLLER_KINDS
from autopilot.params import ParameterError, ParamKind, ParamSpec

#: An autopilot.runtime.AutopilotProcessConfig: named by its fields' paths only, so this
#: module need not import the runtime that imports it.
AutopilotProcessConfig = Any

# -- tunables ---------------------------------------------------------------------------------
PathPart = str | int


def get_path(obj: Any, path: tuple[PathPart, ...]) -> Any:
    """The value at ``path`` (attribute names, tuple indexes) inside ``obj``."""
    for part in path:
        obj = obj[part] if isinstance(part, int) else getattr(obj, part)
    return obj


def replace_path(obj: Any, path: tuple[PathPart, ...], value: Any) -> Any:
    """A copy of the frozen ``obj`` with ``value`` at ``path``; every level re-validates."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(head, int):
        items = list(obj)
        items[head] = replace_path(items[head], rest, value)
        return tuple(items)
    return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})


@dataclass(frozen=True)
class Tunable:
    """A parameter bound to a field of AutopilotProcessConfig (``path``).

    ``labels``: an enum's values 0, 1, ... name these configuration strings.
    ``restart``: the change is stored but takes effect when the process restarts.
    The component it rebuilds is ``path[1]`` for the core's parts, else ``path[0]``.
    """

    name: str
    path: tuple[PathPart, ...]
    minimum: float
    maximum: float
    unit: str = ""
    description: str = ""
    kind: ParamKind = "float"
    labels: tuple[str, ...] = ()
    restart: bool = False

    @property
    def component(self) -> str:
        part = self.path[1] if self.path[0] == "core" and len(self.path) > 2 else self.path[0]
        return str(part)

    def read(self, config: AutopilotProcessConfig) -> float:
        """The parameter value of the configured field."""
        value = get_path(config, self.path)
        if self.labels:
            if value not in self.labels:
                raise ParameterError(f"{self.name}: {value!r} is not one of {self.labels}")
            return float(self.labels.index(value))
        return float(value)

    def to_config(self, value: float) -> Any:
        """The field value of a parameter value."""
        if self.labels:
            return self.labels[int(value)]
        if self.kind == "bool":
            return bool(value)
        return int(value) if self.kind == "int" else float(value)

    def spec(self, config: AutopilotProcessConfig) -> ParamSpec:
        choices = dict(enumerate(self.labels)) if self.labels else None
        return ParamSpec(
            self.name,
            self.read(config),
            self.minimum,
            self.maximum,
            kind="enum" if self.labels else self.kind,
            unit=self.unit,
            description=self.description,
            choices=choices,
        )


def _enum(name: str, path: tuple[PathPart, ...], labels: tuple[str, ...], what: str) -> Tunable:
    # The labels are the parameter's choices: its values are documented with them.
    return Tunable(name, path, 0, len(labels) - 1, description=what, labels=labels)


def _channels(
    name: str,
    path: tuple[PathPart, ...],
    bounds: tuple[tuple[float, float], tuple[float, float]],
    units: tuple[str, str],
    what: str,
) -> tuple[Tunable, ...]:
    """The heave (_H, index 0) and pitch-rate (_Q, index 1) entries of a per-channel pair."""
    return tuple(
        Tunable(f"{name}_{ch}", (*path, i), lo, hi, unit, f"{what}, {label} channel")
        for i, (ch, label, (lo, hi), unit) in enumerate(
            zip("HQ", ("heave", "pitch-rate"), bounds, units, strict=True)
        )
    )


_CTRL: Final = ("core", "control")
_SMC: Final = (*_CTRL, "smc")
_PID: Final = (*_CTRL, "pid")
_LQI: Final = (*_CTRL, "lqi")
_STC: Final = (*_CTRL, "self_tuning")
_GUID: Final = ("core", "guidance")
_TRIM: Final = ("core", "trim")
_EST: Final = ("core", "estimator")
_TMO: Final = ("timeouts",)
_FS: Final = ("failsafes",)

#: Every tunable, in registration (index) order. Names <= 16 characters, ArduPilot style.
TUNABLES: Final[tuple[Tunable, ...]] = (
    _enum("CTRL_TYPE", (*_CTRL, "kind"), CONTROLLER_KINDS, "Depth/pitch controller"),
    # Sliding-mode controllers on (5.1): surfaces (5.5), law (5.8)/(5.14), observer (5.2)-(5.4).
    *_channels(
        "SMC_LAM",
        (*_SMC, "lambda_diag"),
        ((0.0, 5.0), (0.0, 5.0)),
        ("1/s", "1/s"),
        "SMC surface slope Lambda (5.5)",
    ),
    *_channels(
        "SMC_PHI",
        (*_SMC, "phi"),
        ((1e-5, 1.0), (1e-7, 0.1)),
        ("ft/s", "rad/s"),
        "SMC boundary-layer width",
    ),
    *_channels(
        "SMC_K",
        (*_SMC, "k_nom"),
        ((0.0, 1.0), (0.0, 0.01)),
        ("ft/s^2", "rad/s^2"),
        "SMC nominal corrective gain k",
    ),
    *_channels(
        "SMC_ETA",
        (*_SMC, "eta"),
        ((1e-6, 1.0), (1e-8, 0.01)),
        ("ft/s^2", "rad/s^2"),
        "SMC approach-1 margin eta (5.8)",
    ),
    _enum("SMC_SWITCH", (*_SMC, "switching"), ("sign", "sat", "tanh"), "SMC switching function"),
    _enum(
        "SMC_RECONF",
        (*_SMC, "reconfigure"),
        ("on_detection", "always"),
        "Approach 2: disturbance estimate in the law",
    ),
    _enum(
        "SMC_INTEGRAL",
        (*_SMC, "integral"),
        ("internal", "measured"),
        "SMC surface integral",
    ),
    Tunable(
        "OBS_POLE1", (*_SMC, "observer_poles", 0), -20.0, -0.01, "1/s", "Observer (5.2) pole 1"
    ),
    Tunable(
        "OBS_POLE2", (*_SMC, "observer_poles", 1), -20.0, -0.01, "1/s", "Observer (5.2) pole 2"
    ),
    Tunable(
        "OBS_TAU_MIN",
        (*_SMC, "min_tau_f_s"),
        0.0,
        60.0,
        "s",
        "Extraction (5.4) low-pass: shortest time constant",
    ),
    Tunable(
        "OBS_TAU_PER",
        (*_SMC, "extraction_filter_periods"),
        0.0,
        20.0,
        "",
        "Extraction low-pass, in wave periods of TRIM_SEA_STATE",
    ),
    Tunable(
        "SMC_WAVE_PER",
        (*_SMC, "wave_filter_periods"),
        0.0,
        10.0,
        "",
        "SMC wave filter, in wave periods of TRIM_SEA_STATE",
    ),
    *_channels(
        "RES_THR",
        (*_SMC, "residual_thresholds"),
        ((1e-6, 1.0), (1e-8, 0.1)),
        ("ft/s", "rad/s"),
        "Residual threshold (3.19)",
    ),
    Tunable(
        "RES_ON_N",
        (*_SMC, "on_samples"),
        1,
        1000,
        kind="int",
        description="Ticks over the threshold that declare a disturbance",
    ),
    Tunable(
        "RES_OFF_N",
        (*_SMC, "off_samples"),
        1,
        10000,
        kind="int",
        description="Ticks under the threshold that clear it",
    ),
    # Successive-loop PID baseline.
    Tunable("PID_THETA_MAX", (*_PID, "theta_max_deg"), 0.5, 30.0, "deg", "PID pitch command limit"),
    Tunable("PID_PIT_ZETA", (*_PID, "pitch_damping"), 0.1, 5.0, "", "PID pitch-loop damping"),
    Tunable("PID_BW_RATIO", (*_PID, "bandwidth_ratio"), 1.0, 20.0, "", "PID pitch/depth bandwidth"),
    Tunable(
        "PID_DRATE_GAIN",
        (*_PID, "depth_rate_gain"),
        0.0,
        10.0,
        "",
        "PID depth-rate feedback (ft/s per ft/s)",
    ),
    Tunable("PID_DEP_ZETA", (*_PID, "depth_damping"), 0.1, 5.0, "", "PID depth-loop damping"),
    Tunable(
        "PID_ACT_TAU",
        (*_PID, "actuator_time_constant_s"),
        0.0,
        5.0,
        "s",
        "PID design: plane servo time constant",
    ),
    Tunable(
        "PID_ANTIWINDUP", (*_PID, "anti_windup"), 0, 1, kind="bool", description="PID anti-windup"
    ),
    # LQI baseline (Bryson maxima).
    Tunable("LQI_DEP_ERR", (*_LQI, "max_depth_error_ft"), 0.01, 50.0, "ft", "LQI max depth error"),
    Tunable(
        "LQI_PIT_ERR", (*_LQI, "max_pitch_error_deg"), 0.01, 20.0, "deg", "LQI max pitch error"
    ),
    Tunable(
        "LQI_W_ERR", (*_LQI, "max_heave_rate_error_ft_s"), 0.01, 5.0, "ft/s", "LQI max heave error"
    ),
    Tunable(
        "LQI_Q_ERR",
        (*_LQI, "max_pitch_rate_error_deg_s"),
        0.01,
        20.0,
        "deg/s",
        "LQI max pitch-rate error",
    ),
    Tunable("LQI_INT_TIME", (*_LQI, "integral_time_s"), 0.1, 600.0, "s", "LQI integral horizon"),
    Tunable(
        "LQI_ANTIWINDUP", (*_LQI, "anti_windup"), 0, 1, kind="bool", description="LQI anti-windup"
    ),
    # Self-tuning (RLS) comparison.
    Tunable("STC_FORGET", (*_STC, "forgetting"), 0.8, 1.0, "", "RLS forgetting factor"),
    *_channels(
        "STC_LAM",
        (*_STC, "surface_slopes"),
        ((1e-3, 5.0), (1e-3, 5.0)),
        ("1/s", "1/s"),
        "Self-tuning surface slope",
    ),
    *_channels(
        "STC_K",
        (*_STC, "corrective_gain"),
        ((1e-6, 1.0), (1e-8, 0.01)),
        ("ft/s^2", "rad/s^2"),
        "Self-tuning corrective gain",
    ),
    *_channels(
        "STC_PHI",
        (*_STC, "boundary_layer"),
        ((1e-5, 1.0), (1e-7, 0.1)),
        ("ft/s", "rad/s"),
        "Self-tuning boundary layer",
    ),
    Tunable(
        "STC_FILT_TAU",
        (*_STC, "filter_time_constant_s"),
        0.05,
        20.0,
        "s",
        "Self-tuning state-variable filter",
    ),
    Tunable(
        "STC_FLT_DRIFT",
        (*_STC, "fault_drift_threshold"),
        0.01,
        10.0,
        "",
        "Self-tuning fault flag: relative parameter drift",
    ),
    Tunable(
        "STC_FLT_PERS",
        (*_STC, "fault_persistence"),
        1,
        1000,
        kind="int",
        description="Self-tuning fault flag: ticks of drift that raise it",
    ),
    # Guidance: rate/accel-limited depth target filter and the depth envelope.
    Tunable("GUID_SPD_MAX", (*_GUID, "max_speed_ft_s"), 0.01, 5.0, "ft/s", "Max depth rate"),
    Tunable(
        "GUID_ACC_MAX", (*_GUID, "max_accel_ft_s2"), 1e-4, 0.5, "ft/s^2", "Max depth acceleration"
    ),
    Tunable("GUID_DEPTH_MIN", (*_GUID, "min_depth_ft"), 0.0, 1000.0, "ft", "Envelope: shallowest"),
    Tunable("GUID_DEPTH_MAX", (*_GUID, "max_depth_ft"), 0.0, 1000.0, "ft", "Envelope: deepest"),
    Tunable(
        "GUID_APPR_GAIN",
        (*_GUID, "approach_gain_per_s"),
        0.01,
        5.0,
        "1/s",
        "Final approach gain",
    ),
    Tunable(
        "GUID_BRAKE_FRAC",
        (*_GUID, "braking_fraction"),
        0.05,
        1.0,
        "",
        "Braking at this fraction of the max acceleration",
    ),
    _enum(
        "GUID_ENVELOPE",
        (*_GUID, "out_of_envelope"),
        ("clip", "raise"),
        "Target outside the envelope: clip or refuse",
    ),
    # Trim tank.
    _enum("TRIM_MODE", (*_TRIM, "mode"), ("none", "a_priori", "adaptive"), "Trim tank"),
    Tunable(
        "TRIM_SEA_STATE",
        (*_TRIM, "sea_state"),
        0,
        6,
        kind="int",
        description="Expected sea state (Table 2.3's mean load)",
    ),
    Tunable(
        "TRIM_TAU", (*_TRIM, "time_constant_s"), 1.0, 7200.0, "s", "Adaptive trim time constant"
    ),
    Tunable("TRIM_LIMIT", (*_TRIM, "limit_slug"), 1.0, 3000.0, "slug", "Tank content limit"),
    # State estimator.
    _enum("EST_TYPE", (*_EST, "kind"), ("kalman", "pass_through"), "State estimator"),
    Tunable("EST_NSE_DEPTH", (*_EST, "depth_noise_ft"), 1e-4, 5.0, "ft", "Depth noise (1 sigma)"),
    Tunable("EST_NSE_PITCH", (*_EST, "pitch_noise_rad"), 1e-5, 0.1, "rad", "Pitch noise"),
    Tunable(
        "EST_NSE_QRATE", (*_EST, "pitch_rate_noise_rad_s"), 1e-5, 0.1, "rad/s", "Pitch-rate noise"
    ),
    Tunable(
        "EST_NSE_HEAVE", (*_EST, "heave_velocity_noise_ft_s"), 1e-4, 1.0, "ft/s", "Heave noise"
    ),
    Tunable(
        "EST_PN_W", (*_EST, "heave_accel_noise"), 1e-7, 1.0, "ft/s^2/rtHz", "Heave model noise"
    ),
    Tunable(
        "EST_PN_Q", (*_EST, "pitch_accel_noise"), 1e-9, 0.1, "rad/s^2/rtHz", "Pitch model noise"
    ),
    Tunable(
        "EST_DIST_W",
        (*_EST, "heave_disturbance_rate"),
        1e-6,
        1.0,
        "ft/s^3/rtHz",
        "Heave load random walk",
    ),
    Tunable(
        "EST_DIST_Q",
        (*_EST, "pitch_disturbance_rate"),
        1e-8,
        0.1,
        "rad/s^3/rtHz",
        "Pitch load random walk",
    ),
    # The core and the runtime.
    Tunable(
        "LOOP_RATE",
        ("core", "rate_hz"),
        1.0,
        500.0,
        "Hz",
        "Control loop rate; takes effect at restart",
        restart=True,
    ),
    Tunable(
        "WATER_DENSITY",
        ("core", "water_density_kg_m3"),
        950.0,
        1090.0,
        "kg/m^3",
        "Water density for depth from pressure",
    ),
    Tunable(
        "BARO_GND_PRESS",
        ("core", "surface_pressure_pa"),
        80000.0,
        120000.0,
        "Pa",
        "Pressure at the surface",
    ),
    Tunable("FS_DEPTH_TMO", (*_TMO, "depth_s"), 0.02, 10.0, "s", "Depth sensor silence: unhealthy"),
    Tunable("FS_ATT_TMO", (*_TMO, "attitude_s"), 0.02, 10.0, "s", "Attitude silence: unhealthy"),
    Tunable("FS_SERVO_TMO", (*_TMO, "servo_s"), 0.02, 5.0, "s", "Servo status silence: unhealthy"),
    Tunable("FS_PUMP_TMO", (*_TMO, "pump_s"), 0.1, 10.0, "s", "Pump status silence: unhealthy"),
    # Pilot input (MANUAL_CONTROL, autopilot.pilot_input) and STABILIZE's pitch hold.
    Tunable(
        "JS_DEADZONE",
        ("pilot", "deadzone"),
        0.0,
        0.5,
        "",
        "Stick deadband around neutral, fraction of full stick",
    ),
    Tunable("JS_EXPO", ("pilot", "expo"), 0.0, 1.0, "", "Stick expo: 0 linear, 1 cubic"),
    Tunable(
        "STAB_PIT_HZ",
        ("pilot", "pitch_hold_hz"),
        0.001,
        1.0,
        "Hz",
        "STABILIZE pitch hold: natural frequency",
    ),
    Tunable(
        "STAB_PIT_ZETA",
        ("pilot", "pitch_hold_damping"),
        0.1,
        5.0,
        "",
        "STABILIZE pitch hold: damping ratio",
    ),
    # Failsafes of autopilot.modes (ArduSub's names and values for the pilot input).
    _enum(
        "FS_PILOT_INPUT",
        (*_FS, "pilot_input"),
        ("disabled", "warn", "disarm"),
        "No MANUAL_CONTROL for FS_PILOT_TIMEOUT (after a first one)",
    ),
    Tunable(
        "FS_PILOT_TIMEOUT",
        (*_FS, "pilot_timeout_s"),
        0.1,
        3.0,
        "s",
        "Pilot input silence before the pilot-input failsafe",
    ),
    _enum(
        "FS_DEPTH_ENABLE",
        (*_FS, "max_depth"),
        ("disabled", "warn", "disarm", "surface"),
        "Deeper than FS_DEPTH_MAX",
    ),
    Tunable(
        "FS_DEPTH_MAX",
        (*_FS, "max_depth_ft"),
        1.0,
        1000.0,
        "ft",
        "Depth of the max-depth failsafe",
    ),
)
