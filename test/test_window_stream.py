"""The reference node's stream on plain calls (upo_planner.window_stream, no ROS): which window is
due, where it starts, its samples against the reference's, a live switch, the fallback of a
window that leaves the bounds, and a foreign clock that goes back.

Times are integer ns; windows are the CDR bytes the stream returns, read with
afsmc_common.codec.decode_window.
"""

from __future__ import annotations

import pytest
import yaml

from afsmc_common.codec import decode_window
from afsmc_common.stamps import time_from_nanoseconds
from upo_planner.node_parameters import PARAMETERS
from upo_planner.reference import GenericOrbit
from upo_planner.window_stream import WindowStream, WindowTiming

MS = 1_000_000


def _stream(warnings: list | None = None, **overrides) -> WindowStream:
    values = {**{spec.name: spec.default for spec in PARAMETERS},
              "window": 0.5, "publish_period": 0.1, **overrides}
    wall = [0.0]
    return WindowStream(values, clock_ns=lambda: 0, wall=lambda: wall[0],
                        warn=(warnings.append if warnings is not None else lambda text: None))


def _listening() -> bool:
    return True


def _window(data: bytes):
    return decode_window(data)


def test_windows_start_on_the_grid_and_hold_the_references_samples():
    stream = _stream()
    assert stream.take(0, lambda: False) is None, "nobody listens yet: no window"
    window = _window(stream.take(1_234_567, _listening))
    assert window.start_ns == 1 * MS and len(window.times_ns) == 501
    orbit = GenericOrbit()
    for j in (0, 1, 250, 500):
        t = time_from_nanoseconds(window.times_ns[j])
        assert (window.phi[j], window.phi_dot[j], window.phi_ddot[j]) == tuple(orbit.sample(t))


def test_a_window_is_due_after_a_publish_period_or_at_the_middle_or_when_time_goes_back():
    stream = _stream(publish_period=0.4)
    assert stream.take(0, _listening) is not None
    assert stream.take(200 * MS, _listening) is None, "before the middle of the window"
    assert _window(stream.take(250 * MS, _listening)).start_ns == 250 * MS, "the middle"
    assert stream.due(650 * MS, _listening), "a publish period after the last"
    assert stream.due(100 * MS, _listening), "before the last start: a restart"
    stream = _stream()
    stream.take(0, _listening)
    assert stream.take(99 * MS, _listening) is None
    assert _window(stream.take(100 * MS, _listening)).start_ns == 100 * MS
    assert stream.windows_published == 2


def test_a_clock_behind_the_newest_is_not_taken_and_warned():
    warnings: list[str] = []
    stream = _stream(warnings)
    stream.take(5_000 * MS, _listening)
    assert stream.take(1_000 * MS, _listening) is None
    assert stream.counters()["clock_backwards"] == 1 and "behind the newest" in warnings[0]
    assert stream.now_ns == 5_000 * MS


def test_a_live_switch_is_continuous_and_a_bad_one_is_refused_with_the_reason():
    stream = _stream()
    current = _live(stream)
    first = _window(stream.take(0, _listening))
    with pytest.raises(ValueError, match="phi_ddot_d"):
        stream.switch(current, {"frequency": 20.0}, 0)
    switched = _window(stream.switch(current, {"amplitude": 2.5}, 0))
    assert switched.start_ns == 0 and switched.phi[0] == first.phi[0], "blended from the same sample"
    assert switched.phi[-1] != first.phi[-1], "the new reference takes over"
    with pytest.raises(ValueError, match="transition"):
        stream.switch(current, {"transition": 0.0}, 0)


def test_a_window_beyond_the_bounds_goes_back_to_the_reference_before_the_switch():
    stream = _stream()
    current = _live(stream)
    entries = [{"at": 0.0, "reference": {"type": "generic_orbit"}}]
    entries += [{"at": float(k), "reference": {"type": "generic_orbit", "amplitude": 2.0 + 0.01 * k}}
                for k in range(1, 22)]
    entries.append({"at": 30.0, "reference": {"type": "generic_orbit", "amplitude": 20.0,
                                              "frequency": 20.0}})
    options = yaml.safe_dump({"transition": 0.5, "schedule": entries})
    stream.take(0, _listening)
    stream.switch(current, {"reference_type": "switching", "options": options}, 0)
    assert stream.reverted is None
    window = _window(stream.take(30_000 * MS, _listening))
    assert stream.reverted == current, "the parameters before the switch, for the node to set"
    orbit = GenericOrbit()
    assert [window.phi[j] for j in (0, 500)] == [
        orbit.sample(time_from_nanoseconds(30_000 * MS + j * MS))[0] for j in (0, 500)]


def test_window_timing_refuses_a_window_off_the_sample_grid():
    with pytest.raises(ValueError, match="whole multiple"):
        WindowTiming(0.5, 0.1, 0.0003)
    assert WindowTiming(0.5, 0.4, 0.001).check_period_ns() == 125 * MS, "a quarter window"


def _live(stream: WindowStream) -> dict:
    from upo_planner.node_parameters import LIVE_PARAMETERS
    defaults = {spec.name: spec.default for spec in PARAMETERS}
    return {name: defaults[name] for name in LIVE_PARAMETERS}
