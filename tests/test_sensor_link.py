"""Sensor link codec (plant -> autopilot over UDP) and the truth log's records."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.mavlink import MavEndpoint, mavlink
from hil.sensor_link import (
    KG_PER_SLUG,
    N_PER_LBF,
    SensorDecoder,
    SensorLimits,
    SensorSample,
    decode_truth,
    encode_sensors,
    encode_truth,
)
from hil.tlog import TlogWriter, read_tlog
from plant_sim.plant import Plant, PlantConfig, TruthSample
from plant_sim.sensors import SensorReading, SensorSuite, sensor_preset
from plant_sim.waves import SeaConfig, SeaEvent, SeaScheduleConfig

WAIT_S = 2.0  # deadline for a datagram to cross loopback; not a timing assertion
#: Random values change faster (and reach further) than a vehicle's: these tests check
#: the codec, so the plausibility limits are lifted (tested in test_fuzz_sensor_link).
CODEC_LIMITS = SensorLimits(
    max_pressure_pa=1e9, max_pressure_rate_pa_s=1e12, max_pitch_rate_rad_s=1e6
)
FT = 0.3048


def _reading(**kw: object) -> SensorReading:
    base = {
        "time_s": 0.0,
        "pressure_pa": 192_345.678,
        "pitch_rad": -0.0123,
        "pitch_rate_rad_s": 0.00042,
        "heave_velocity_ft_s": 0.31,
        "pressure_fresh": True,
        "pitch_fresh": True,
        "pitch_rate_fresh": True,
        "heave_velocity_fresh": True,
    }
    base.update(kw)
    return SensorReading(**base)  # type: ignore[arg-type]


def _f32_tol(x: float) -> float:
    """One float32 step at |x| (the wire resolution of a value sent as x)."""
    return float(np.spacing(np.float32(abs(x))))


def _mav() -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=2, srcComponent=220)


def _over_the_wire(messages: list[mavlink.MAVLink_message]) -> list[mavlink.MAVLink_message]:
    """Pack and parse again, as a receiver sees them (no sockets)."""
    sender, receiver = _mav(), mavlink.MAVLink(None)
    out = []
    for msg in messages:
        parsed = receiver.parse_buffer(msg.pack(sender))
        assert parsed is not None and len(parsed) == 1
        out.append(parsed[0])
    return out


def _decode(messages: list[mavlink.MAVLink_message], decoder: SensorDecoder) -> SensorSample:
    results = [decoder.feed(m) for m in _over_the_wire(messages)]
    assert all(r is None for r in results[:-1])
    assert results[-1] is not None
    return results[-1]


def _assert_matches(sample: SensorSample, reading: SensorReading) -> None:
    assert reading.pressure_pa is not None
    assert reading.pitch_rad is not None and reading.pitch_rate_rad_s is not None
    assert reading.heave_velocity_ft_s is not None
    assert sample.pressure_pa is not None
    assert abs(sample.pressure_pa - reading.pressure_pa) <= 100.0 * _f32_tol(
        reading.pressure_pa / 100.0
    )
    assert sample.pitch_rad == pytest.approx(reading.pitch_rad, abs=_f32_tol(reading.pitch_rad))
    assert sample.pitch_rate_rad_s == pytest.approx(
        reading.pitch_rate_rad_s, abs=_f32_tol(reading.pitch_rate_rad_s)
    )
    assert sample.heave_velocity_ft_s == pytest.approx(
        reading.heave_velocity_ft_s, abs=_f32_tol(reading.heave_velocity_ft_s * FT) / FT
    )


@pytest.fixture
def link() -> Iterator[tuple[MavEndpoint, MavEndpoint]]:
    autopilot = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1)
    try:
        simulator = MavEndpoint("udpout", "127.0.0.1", autopilot.port, 2, 220)
        try:
            yield simulator, autopilot
        finally:
            simulator.close()
    finally:
        autopilot.close()


def test_readings_cross_udp_and_decode_to_the_input(
    link: tuple[MavEndpoint, MavEndpoint],
) -> None:
    simulator, autopilot = link
    rng = np.random.default_rng(5)
    readings = [
        _reading(
            time_s=0.02 * k,
            pressure_pa=float(rng.uniform(101_325.0, 400_000.0)),
            pitch_rad=float(rng.uniform(-0.5, 0.5)),
            pitch_rate_rad_s=float(rng.normal(0.0, 0.01)),
            heave_velocity_ft_s=float(rng.normal(0.0, 0.5)),
        )
        for k in range(25)
    ]
    for k, reading in enumerate(readings):
        for msg in encode_sensors(simulator.mav, reading, 20_000 * k):
            assert simulator.send(msg)

    decoder = SensorDecoder(CODEC_LIMITS)
    samples: list[SensorSample] = []
    while len(samples) < len(readings) and (msg := autopilot.recv(WAIT_S)) is not None:
        if (sample := decoder.feed(msg)) is not None:
            samples.append(sample)
    assert [s.time_usec for s in samples] == [20_000 * k for k in range(25)]
    for sample, reading in zip(samples, readings, strict=True):
        _assert_matches(sample, reading)
    assert decoder.rejected_total == 0 and decoder.orphaned == 0
    assert autopilot.bad_packets == 0


@settings(max_examples=200, deadline=None)
@given(
    pressure=st.floats(1.0, 2e7),
    pitch=st.floats(-math.pi, math.pi),
    rate=st.floats(-10.0, 10.0),
    heave=st.floats(-20.0, 20.0),
    time_usec=st.integers(0, 2**32 * 1000 - 1),
)
def test_codec_round_trip_within_float32(
    pressure: float, pitch: float, rate: float, heave: float, time_usec: int
) -> None:
    reading = _reading(
        pressure_pa=pressure, pitch_rad=pitch, pitch_rate_rad_s=rate, heave_velocity_ft_s=heave
    )
    sample = _decode(encode_sensors(_mav(), reading, time_usec), SensorDecoder(CODEC_LIMITS))
    assert sample.time_usec == time_usec
    _assert_matches(sample, reading)


def test_message_layout_and_flag_bits() -> None:
    messages = encode_sensors(_mav(), _reading(), 1_234_567)
    assert [m.get_type() for m in messages] == ["ATTITUDE", "ODOMETRY", "HIL_SENSOR"]
    attitude, odometry, sensor = messages
    assert attitude.time_boot_ms == 1_234
    assert attitude.pitchspeed == 0.00042 and attitude.roll == 0.0 and attitude.yaw == 0.0
    assert sensor.time_usec == 1_234_567
    assert sensor.fields_updated == (
        mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE | mavlink.HIL_SENSOR_UPDATED_YGYRO
    )
    assert sensor.abs_pressure == pytest.approx(1923.45678)
    assert sensor.ygyro == 0.00042
    assert (sensor.xgyro, sensor.zgyro, sensor.xacc, sensor.diff_pressure) == (0, 0, 0, 0)
    assert odometry.child_frame_id == mavlink.MAV_FRAME_BODY_FRD
    assert odometry.vz == pytest.approx(0.31 * FT)
    assert math.isnan(odometry.vx) and math.isnan(odometry.z) and math.isnan(odometry.q[0])
    assert math.isnan(odometry.velocity_covariance[0])


def test_dropped_out_channels_are_absent() -> None:
    messages = encode_sensors(
        _mav(), _reading(pressure_pa=None, pitch_rad=None, heave_velocity_ft_s=None), 5_000
    )
    assert [m.get_type() for m in messages] == ["HIL_SENSOR"]
    assert messages[0].fields_updated == mavlink.HIL_SENSOR_UPDATED_YGYRO
    sample = _decode(messages, SensorDecoder())
    assert sample.pressure_pa is None and sample.pitch_rad is None
    assert sample.heave_velocity_ft_s is None
    assert sample.pitch_rate_rad_s == pytest.approx(0.00042)

    no_rate = encode_sensors(_mav(), _reading(pitch_rate_rad_s=None), 5_000)
    assert no_rate[-1].fields_updated == mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE
    assert math.isnan(no_rate[0].pitchspeed)
    assert _decode(no_rate, SensorDecoder()).pitch_rate_rad_s is None


def test_held_values_are_not_flagged_as_new() -> None:
    held = _reading(
        pressure_fresh=False, pitch_fresh=False, pitch_rate_fresh=False, heave_velocity_fresh=False
    )
    messages = encode_sensors(_mav(), held, 40_000)
    assert [m.get_type() for m in messages] == ["HIL_SENSOR"]
    assert messages[0].fields_updated == 0
    assert _decode(messages, SensorDecoder()) == SensorSample(40_000, None, None, None, None)


def test_a_realistic_sensor_suite_through_the_codec() -> None:
    """Plant readings at 20/50 Hz over 50 Hz ticks: fresh exactly when the sensor sampled."""
    suite = SensorSuite(sensor_preset("realistic"))
    decoder, mav = SensorDecoder(), _mav()
    x = np.array([0.1, 0.001, 0.02, 30.0])
    for k in range(10):
        t = 0.02 * k
        reading = suite.sample(t, x)
        sample = _decode(encode_sensors(mav, reading, round(t * 1e6)), decoder)
        assert (sample.pressure_pa is not None) == reading.pressure_fresh
        assert (sample.pitch_rad is not None) == reading.pitch_fresh
        assert sample.heave_velocity_ft_s is None  # no heave sensor in this preset
    assert decoder.samples == 10


def _sensor(time_usec: int, pressure_hpa: float, rate: float) -> mavlink.MAVLink_message:
    bits = mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE | mavlink.HIL_SENSOR_UPDATED_YGYRO
    return mavlink.MAVLink_hil_sensor_message(
        time_usec, 0, 0, 0, 0, rate, 0, 0, 0, 0, pressure_hpa, 0, 0, 0, bits
    )


def _attitude(time_ms: int, pitch: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_attitude_message(time_ms, 0, pitch, 0, 0, 0, 0)


def _odometry(time_usec: int, vz: float, frame: int) -> mavlink.MAVLink_message:
    nan = math.nan
    cov = [nan] + [0.0] * 20
    return mavlink.MAVLink_odometry_message(
        time_usec, 1, frame, nan, nan, nan, [nan] * 4, nan, nan, vz, nan, nan, nan, cov, cov
    )


FIELD_OF_CHANNEL = {
    "pressure": "pressure_pa",
    "pitch": "pitch_rad",
    "pitch_rate": "pitch_rate_rad_s",
    "heave_velocity": "heave_velocity_ft_s",
}


@pytest.mark.parametrize(
    ("messages", "channel"),
    [
        ([_sensor(1_000, -5.0, 0.0)], "pressure"),
        ([_sensor(1_000, 0.0, 0.0)], "pressure"),
        ([_sensor(1_000, math.inf, 0.0)], "pressure"),
        ([_sensor(1_000, 1013.0, math.nan)], "pitch_rate"),
        ([_attitude(1, math.nan), _sensor(1_000, 1013.0, 0.0)], "pitch"),
        ([_attitude(1, 3.5), _sensor(1_000, 1013.0, 0.0)], "pitch"),
        ([_attitude(1, -3.2), _sensor(1_000, 1013.0, 0.0)], "pitch"),
        ([_odometry(1_000, math.nan, 12), _sensor(1_000, 1013.0, 0.0)], "heave_velocity"),
        ([_odometry(1_000, 0.1, 1), _sensor(1_000, 1013.0, 0.0)], "heave_velocity"),
    ],
)
def test_invalid_values_are_dropped_and_counted(
    messages: list[mavlink.MAVLink_message], channel: str
) -> None:
    decoder = SensorDecoder()
    sample = _decode(messages, decoder)
    assert getattr(sample, FIELD_OF_CHANNEL[channel]) is None
    assert decoder.rejected[channel] == 1
    assert decoder.rejected_total == 1


def test_parts_of_a_lost_tick_are_not_merged_into_the_next() -> None:
    decoder = SensorDecoder()
    # Tick 1's ATTITUDE and ODOMETRY arrive but its HIL_SENSOR is lost.
    messages = [
        _attitude(1, 0.2),
        _odometry(1_000, 0.1, 12),
        _attitude(2, 0.3),
        _sensor(3_000, 1013.0, 0.0),
    ]
    sample = _decode(messages, decoder)
    assert sample.pitch_rad is None and sample.heave_velocity_ft_s is None
    assert decoder.orphaned == 3
    assert decoder.feed(_sensor(4_000, 1013.0, 0.0)) == SensorSample(
        4_000, 101_300.0, None, 0.0, None
    )


@pytest.mark.parametrize("time_usec", [-1, 1.5, True, 2**32 * 1000])
def test_bad_sensor_times_are_refused(time_usec: object) -> None:
    with pytest.raises(ValueError, match="time_usec"):
        encode_sensors(_mav(), _reading(), time_usec)  # type: ignore[arg-type]


# -- truth log ------------------------------------------------------------------------------
def _truth(**kw: object) -> TruthSample:
    base = {
        "time_s": 12.34,
        "state": np.array([0.21, -0.0031, 0.045, 37.5]),
        "elevation_ft": -1.7,
        "wave_load": np.array([-2.5e4, 3.1e5]),
        "actuators": np.array([0.12, -0.3, 4.25]),
        "effective_input": np.array([0.12, -0.3, 4.25]),
        "at_surface": False,
    }
    base.update(kw)
    return TruthSample(**base)  # type: ignore[arg-type]


def _assert_row(row: object, truth: TruthSample) -> None:
    expected = {
        "w_ft_s": truth.state[0],
        "q_rad_s": truth.state[1],
        "theta_rad": truth.state[2],
        "depth_ft": truth.state[3],
        "elevation_ft": truth.elevation_ft,
        "z_wave_lbf": truth.wave_load[0],
        "m_wave_lbf_ft": truth.wave_load[1],
        "bow_rad": truth.actuators[0],
        "stern_rad": truth.actuators[1],
        "tank_slug": truth.actuators[2],
    }
    for name, value in expected.items():
        assert getattr(row, name) == pytest.approx(value, rel=2e-7, abs=1e-9), name
    assert row.at_surface is truth.at_surface  # type: ignore[attr-defined]


def test_truth_round_trip_through_a_tlog(tmp_path: Path) -> None:
    truths = [
        _truth(),
        _truth(state=np.array([-0.05, 0.002, -0.1, 0.0]), at_surface=True, elevation_ft=0.4),
    ]
    mav = _mav()
    with TlogWriter(tmp_path / "truth.tlog") as log:
        for k, truth in enumerate(truths):
            log.write_messages(mav, encode_truth(mav, truth, 12_340_000 + 100_000 * k))
            # Link traffic in the same log must not disturb the rows.
            log.write_messages(mav, encode_sensors(mav, _reading(), 12_340_000 + 100_000 * k))
    rows = decode_truth(read_tlog(tmp_path / "truth.tlog").messages())
    assert [r.time_s for r in rows] == [12.34, 12.44]
    for row, truth in zip(rows, truths, strict=True):
        _assert_row(row, truth)


def test_truth_standard_fields() -> None:
    truth = _truth()
    messages = _over_the_wire(encode_truth(_mav(), truth, 1_000_000, speed_ft_s=8.43))
    hsq = messages[-1]
    assert hsq.get_type() == "HIL_STATE_QUATERNION"
    assert hsq.alt == round(-37.5 * FT * 1000)
    w, theta = 0.21, 0.045
    assert hsq.vz == round((w * math.cos(theta) - 8.43 * math.sin(theta)) * FT * 100)
    assert hsq.attitude_quaternion[0] == pytest.approx(math.cos(theta / 2), rel=1e-7)
    assert hsq.attitude_quaternion[2] == pytest.approx(math.sin(theta / 2), rel=1e-6)
    named = {m.name: m.value for m in messages[:-1]}
    assert all(len(name) <= 10 for name in named)
    assert named["Zwave_N"] == pytest.approx(-2.5e4 * 4.448222, rel=1e-6)
    assert named["Mwave_Nm"] == pytest.approx(3.1e5 * 4.448222 * FT, rel=1e-6)
    assert named["tank_kg"] == pytest.approx(4.25 * 14.593903, rel=1e-6)
    assert named["bow_deg"] == pytest.approx(math.degrees(0.12), rel=1e-6)
    assert named["at_surface"] == 0.0
    assert math.isclose(N_PER_LBF, 4.4482216153, rel_tol=1e-8)  # the definition of the lbf
    assert math.isclose(KG_PER_SLUG, 14.5939029, rel_tol=1e-8)


def test_truth_of_a_running_plant_in_a_sea() -> None:
    sea = SeaScheduleConfig(events=(SeaEvent(sea=SeaConfig(sea_state=5, seed=3)),))
    plant = Plant(PlantConfig(sea=sea))
    plant.advance([0.1, -0.1, 0.0], 2.0)
    truth = plant.truth()
    rows = decode_truth(_over_the_wire(encode_truth(_mav(), truth, round(truth.time_s * 1e6))))
    assert len(rows) == 1 and rows[0].time_s == pytest.approx(2.0)
    assert abs(rows[0].z_wave_lbf) > 0.0
    _assert_row(rows[0], truth)


def test_truth_named_values_of_another_tick_are_not_used() -> None:
    mav = _mav()
    first = encode_truth(mav, _truth(), 1_000_000)
    second = encode_truth(mav, replace(_truth(), elevation_ft=2.0), 2_000_000)
    # Tick 1's HIL_STATE_QUATERNION lost: its named values must not fill tick 2's row.
    rows = decode_truth(_over_the_wire(first[:-1] + second[-1:]))
    assert len(rows) == 1
    assert math.isnan(rows[0].depth_ft) and rows[0].at_surface is None
    assert rows[0].theta_rad == pytest.approx(0.045, rel=1e-6)


def test_truth_with_a_non_finite_state_is_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        encode_truth(_mav(), _truth(state=np.array([0.0, 0.0, math.nan, 1.0])), 0)


def test_the_in_process_core_gets_what_the_sensor_link_carries() -> None:
    """hil.inprocess hands the core the fresh values only, as the link does: on the bow
    jam's 50 Hz loop the realistic 20 Hz pressure sensor gives a depth on 20 ticks of
    each 50, and every value the core gets is the one the HIL decoder would give."""
    from autopilot.core import DepthAutopilot
    from hil.inprocess import simulate
    from hil.scenario import inprocess_spec, load_scenario

    spec = inprocess_spec(load_scenario(Path("scenarios/ss6_bow_jam.toml")))
    spec = replace(spec, duration_s=2.0)
    seen, sensed = [], []
    tick, sense = DepthAutopilot.tick, Plant.sense

    def record_tick(self: DepthAutopilot, sample: object, applied: object) -> object:
        seen.append(sample)
        return tick(self, sample, applied)  # type: ignore[arg-type]

    def record_sense(self: Plant) -> SensorReading:
        sensed.append(sense(self))
        return sensed[-1]

    DepthAutopilot.tick = record_tick  # type: ignore[method-assign,assignment]
    Plant.sense = record_sense  # type: ignore[method-assign]
    try:
        simulate(spec)
    finally:
        DepthAutopilot.tick, Plant.sense = tick, sense  # type: ignore[method-assign]
    assert len(seen) == len(sensed) == 100
    depths = [s.pressure_pa is not None for s in seen]  # type: ignore[attr-defined]
    assert sum(depths[:50]) == sum(depths[50:]) == 20  # 20 Hz on 50 Hz ticks
    decoder, mav = SensorDecoder(), _mav()
    for k, (sample, reading) in enumerate(zip(seen, sensed, strict=True)):
        wire = _decode(encode_sensors(mav, reading, 20_000 * k), decoder)
        for name in ("pressure_pa", "pitch_rad", "pitch_rate_rad_s", "heave_velocity_ft_s"):
            got, carried = getattr(sample, name), getattr(wire, name)
            assert (got is None) == (carried is None), (k, name)
            if got is not None:  # float32 on the wire
                assert got == pytest.approx(carried, abs=_f32_tol(got)), (k, name)
