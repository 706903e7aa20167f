"""Property-based and bounded-time fuzzing of the sensor decoder (hil.sensor_link.
SensorDecoder): any sensor-link message with any values never raises; what comes out is
plausible (SensorLimits), in strictly increasing time within the bounded step, and packs
into the uint32 ms fields; forged samples out of step are rejected and counted, and the
genuine stream goes on."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.mavlink import mavlink
from hil.sensor_link import (
    MAX_TIME_USEC,
    RESYNC_SAMPLES,
    SensorDecoder,
    SensorLimits,
    SensorSample,
    encode_sensors,
)
from plant_sim.sensors import SensorReading
from tests.fuzz_bytes import mutate
from tests.mav_strategies import classes_named, wire_message

SENSOR_MESSAGES = classes_named("HIL_SENSOR", "ATTITUDE", "ODOMETRY")
LIMITS = SensorLimits()
FUZZ_S = 1.5  # the bounded-time target's budget in the suite, not a timing assertion


def _check(samples: list[SensorSample], decoder: SensorDecoder) -> None:
    times = [s.time_usec for s in samples]
    assert times == sorted(set(times))
    assert all(0 <= t <= MAX_TIME_USEC for t in times)
    if decoder.resyncs == 0:
        steps = np.diff(times)
        assert (steps <= LIMITS.max_step_s * 1e6).all()
    for s in samples:
        if s.pressure_pa is not None:
            assert 0.0 < s.pressure_pa <= LIMITS.max_pressure_pa
        if s.pitch_rad is not None:
            assert abs(s.pitch_rad) <= math.pi + 1e-6
        if s.pitch_rate_rad_s is not None:
            assert abs(s.pitch_rate_rad_s) <= LIMITS.max_pitch_rate_rad_s
        if s.heave_velocity_ft_s is not None:
            assert abs(s.heave_velocity_ft_s) <= LIMITS.max_heave_ft_s
        # What the runtime packs from a sample's time: must fit time_boot_ms (uint32).
        mavlink.MAVLink_attitude_message(s.time_usec // 1000, 0, 0, 0, 0, 0, 0).pack(
            mavlink.MAVLink(None)
        )


@pytest.mark.untraced
@settings(max_examples=300, deadline=None)
@given(st.lists(wire_message(SENSOR_MESSAGES), max_size=30))
def test_any_sensor_messages_give_only_plausible_samples(messages: list[Any]) -> None:
    decoder = SensorDecoder()
    samples = [s for m in messages if (s := decoder.feed(m)) is not None]
    _check(samples, decoder)
    assert decoder.samples == len(samples)


def _genuine(mav: mavlink.MAVLink, k: int) -> list[Any]:
    reading = SensorReading(
        0.02 * k, 150_000.0 + 10.0 * k, 0.01, 0.0, None, True, True, True, False
    )
    return encode_sensors(mav, reading, 20_000 * k)


@settings(max_examples=100, deadline=None)
@given(
    forged_time=st.one_of(
        st.integers(0, 2**64 - 1), st.sampled_from([2**62, 10**10, 0, 2**32 * 1000])
    ),
    at=st.integers(1, 18),
)
def test_a_forged_sample_out_of_step_is_rejected_and_the_stream_goes_on(
    forged_time: int, at: int
) -> None:
    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    decoder = SensorDecoder()
    samples = []
    for k in range(20):
        if k == at:
            forged = mav.hil_sensor_encode(forged_time, *[0.0] * 9, 1013.0, 0, 0, 0, 1)
            if (s := decoder.feed(forged)) is not None:
                samples.append(s)
        for msg in _genuine(mav, k):
            if (s := decoder.feed(msg)) is not None:
                samples.append(s)
    genuine_times = [20_000 * k for k in range(20)]
    in_step = 20_000 * (at - 1) < forged_time <= 20_000 * (at - 1) + LIMITS.max_step_s * 1e6
    if in_step:  # a forgery inside the step cannot be told from data: signing's job
        assert forged_time in [s.time_usec for s in samples] or decoder.rejected["time"] > 0
    else:
        assert [s.time_usec for s in samples] == genuine_times
        assert decoder.rejected["time"] == 1
    _check(samples, decoder)


def test_a_stalled_plant_that_resumes_is_followed_after_a_few_samples() -> None:
    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    decoder = SensorDecoder()
    ticks = list(range(5)) + list(range(500, 500 + RESYNC_SAMPLES + 3))  # a 10 s stall
    got = [s.time_usec for k in ticks for m in _genuine(mav, k) if (s := decoder.feed(m))]
    assert got == [20_000 * k for k in ticks[:5]] + [
        20_000 * k for k in ticks[5 + RESYNC_SAMPLES - 1 :]
    ]
    assert decoder.resyncs == 1 and decoder.rejected["time"] == RESYNC_SAMPLES - 1


def test_a_pressure_spike_costs_two_samples_a_step_one() -> None:
    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    decoder = SensorDecoder()
    pressures = [150_000.0] * 5 + [330_000.0] + [150_000.0] * 3 + [180_000.0] * 4  # 60 ft spike
    out = []
    for k, p in enumerate(pressures):
        reading = SensorReading(0.02 * k, p, 0.0, 0.0, None, True, True, True, False)
        for msg in encode_sensors(mav, reading, 20_000 * k):
            if (s := decoder.feed(msg)) is not None:
                out.append(s.pressure_pa)
    assert out[5] is None and out[6] is None  # the spike, and the way back from it
    assert out[9] is None and out[10] == 180_000.0  # a 3 m step in one tick: one sample
    assert decoder.rejected["pressure"] == 3


def test_mutated_sensor_packets_for_a_bounded_time_never_break_the_decoder() -> None:
    rng = np.random.default_rng(1660)
    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    packets = [m.pack(mav) for k in range(50) for m in _genuine(mav, k)]
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    decoder, samples = SensorDecoder(), []
    end = time.monotonic() + FUZZ_S
    while time.monotonic() < end:
        for msg in parser.parse_buffer(mutate(packets, rng)) or ():
            if msg.get_type() != "BAD_DATA" and (s := decoder.feed(msg)) is not None:
                samples.append(s)
        parser.buf, parser.buf_index = bytearray(), 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    _check(samples, decoder)
