"""The timing record and the simulated vblank clock, through the real output loop on the virtual panel."""

import json

import numpy as np
import pytest

from drivers.loop import play
from drivers.panels import VirtualOutput
from drivers.prototype import Prototype
from drivers.sequence import SubframeSequence
from drivers.timing import TimingRecord, VblankClock

SEQ = SubframeSequence({"front": np.zeros((1, 2, 8, 8, 3), dtype=np.uint16),
                        "back": np.full((1, 2, 8, 8, 3), 40000, dtype=np.uint16)})


def run_at_120hz(slow_flips: dict[int, float]):
    clock = VblankClock(120, realtime=False)
    with VirtualOutput(Prototype.virtual(SEQ.shapes, refresh_hz=120), 4, clock) as out:
        return play(out, SEQ, 30, lambda flip: clock.stall(slow_flips.get(flip.index, 0.0)))


def test_no_slow_frame_no_drop():
    summary = run_at_120hz({}).summary()
    assert summary["frames"] == 60 and summary["dropped"] == 0
    assert summary["interval_mean_s"] == pytest.approx(1 / 120) and summary["interval_std_s"] < 1e-9


def test_one_slow_frame_is_exactly_one_drop():
    record = run_at_120hz({20: 1.5 / 120})  # the work after flip 20 overruns the period by half
    summary = record.summary()
    assert summary["dropped"] == 1 and summary["dropped_at"] == [21]
    assert record.intervals[20] == pytest.approx(2 / 120)


def test_a_very_slow_frame_is_still_one_late_flip():
    assert run_at_120hz({5: 10 / 120}).summary()["dropped_at"] == [6]


def test_drop_threshold_is_1_2_periods():
    record = TimingRecord(100)
    for t in (0.0, 0.01, 0.0219, 0.0340, 0.0440):  # intervals 10, 11.9, 12.1, 10 ms
        record.flip(t)
    assert list(record.dropped_at) == [3]


def test_flips_that_do_not_wait_for_vblank_are_flagged():
    record = TimingRecord(60)
    for t in (0.0, 1 / 60, 1 / 60 + 0.001, 2 / 60 + 0.001):
        record.flip(t)
    assert list(record.early_at) == [2] and record.summary()["dropped"] == 0
    assert "1 early (vsync not in effect?)" in record.text()


def test_timing_json_has_the_listed_keys(tmp_path):
    record = run_at_120hz({})
    record.write(tmp_path / "timing.json")
    data = json.loads((tmp_path / "timing.json").read_text())
    assert {"frames", "dropped", "interval_mean_s", "interval_std_s", "refresh_hz"} <= set(data)
    assert data["refresh_hz"] == 120 and len(data["timestamps_s"]) == data["frames"] == 60
    assert "60 flips at 120 Hz, 0 dropped" in record.text()
