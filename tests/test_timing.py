"""The timing record and the simulated vblank clock, through the real output loop on the virtual panel."""

import json

import numpy as np
import pytest
from hwdisplay.drivers.hdr_loop import play_hdr
from hwdisplay.drivers.loop import play
from hwdisplay.drivers.panels import VirtualOutput
from hwdisplay.drivers.prototype import PanelSpec, Prototype
from hwdisplay.drivers.sequence import SubframeSequence
from hwdisplay.drivers.timing import TimingRecord, VblankClock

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


def test_drops_are_counted_against_the_nominal_and_the_measured_period():
    """Panels that run at 59.5 Hz under a nominal 60: an interval of 20.1 ms is a drop against 1.2 nominal
    periods (20.0 ms) but not against 1.2 measured ones (20.17 ms, PsychoPy's threshold); 20.3 ms is both."""
    period = 1 / 59.5
    intervals = [period] * 20 + [0.0201] + [period] * 20 + [0.0203] + [period] * 5
    record = TimingRecord(60)
    for t in np.concatenate([[0.0], np.cumsum(intervals)]):
        record.flip(float(t))
    s = record.summary()
    assert s["measured_period_s"] == pytest.approx(period) and s["measured_refresh_hz"] == pytest.approx(59.5)
    assert s["drop_threshold_s"] == pytest.approx(0.02)
    assert s["measured_drop_threshold_s"] == pytest.approx(1.2 * period)
    assert s["dropped_at"] == [21, 42] and s["dropped"] == 2
    assert list(record.dropped_measured_at) == [42] and s["dropped_measured"] == 1
    assert "(nominal 16.667 ms, measured 16.807 ms: 1 dropped against it)" in record.text()


def test_a_two_second_pause_is_acknowledged_and_not_counted(tmp_path):
    """Space at flip 10, two simulated seconds of slow refreshes while paused (each would be a drop), a step,
    Space again: every counted interval is one period, the paused flips are marked and listed, and every
    pause, step and resume was one line to the operator."""
    clock = VblankClock(60, realtime=False)
    lines: list[str] = []
    with VirtualOutput(Prototype.virtual(SEQ.shapes), 4, clock) as out:
        pause: dict[str, float] = {}

        def on_flip(flip):
            if flip.index == 10:
                out.press("space")
            if lines[-1].startswith(("paused", "step")):
                pause.setdefault("from", clock.now())
                clock.stall(0.05)  # a slow refresh while paused (three periods)
                if clock.now() - pause["from"] >= 1.0 and "stepped" not in pause:
                    pause["stepped"] = clock.now()
                    out.press("right")
                elif clock.now() - pause["from"] >= 2.0:
                    out.press("space")

        record = play(out, SEQ, 40, on_flip, lines.append)
    s = record.summary()
    paused = [i for i, p in enumerate(record.paused) if p]
    assert lines[0] == "Esc/Q quit, Space pause/resume, Right/N step one subframe while paused"
    assert lines[1:] == ["paused on frame 0, subframe 1 (Space resumes, Right/N steps)", "step to frame 0, subframe 0",
                         "resumed at frame 0, subframe 0"]
    assert paused == list(range(11, 11 + len(paused))) and len(paused) > 30
    assert np.count_nonzero(np.diff(record.timestamps) > 1.2 / 60) > 30  # what the pause would have added
    assert s["dropped"] == 0 and s["dropped_measured"] == 0 and s["interval_std_s"] < 1e-9
    assert s["frames"] == 80 + len(paused) - 1 and s["paused_flips"] == len(paused)  # the step moved one on
    assert s["paused_s"] >= 2.0 and s["interval_mean_s"] == pytest.approx(1 / 60)
    record.write(tmp_path / "timing.json")
    assert json.loads((tmp_path / "timing.json").read_text())["paused_at"] == paused


def test_a_paused_hdr_still_is_not_counted_and_says_how_long_it_was_held():
    """The HDR loop on one LCD frame held until Q: a pause with slow refreshes is acknowledged and left out
    of the counts, and the summary says how long the still was held, not how many refreshes it took."""
    clock = VblankClock(60, realtime=False)
    lines: list[str] = []
    with VirtualOutput(Prototype([PanelSpec("lcd", (8, 4))]), 2, clock, readback=False) as out:
        def on_flip(flip):
            if flip.index in (5, 60):
                out.press("space")
            elif flip.index == 90:
                out.press("q")
            if lines[-1].startswith("paused"):
                clock.stall(0.1)  # slow refreshes while paused: 2 simulated seconds to the resume at flip 60

        report = play_hdr(out, [np.full((4, 8, 3), 0.5)], np.array([[0.2, 0.4]]), None, loop=True,
                          on_flip=on_flip, notify=lines.append)
    s = report.timing.summary()
    assert lines == ["Esc/Q quit, Space pause/resume", "paused on frame 0 (Space resumes)", "resumed at frame 0"]
    assert [i for i, p in enumerate(report.timing.paused) if p] == list(range(6, 61))
    assert s["dropped"] == 0 and s["paused_flips"] == 55 and s["frames"] == 91
    # 90 intervals: the 55 after a stall (flips 6-60) of 0.1 s (six periods), 35 of one period; and the last
    # flip's own period
    held = 55 * 0.1 + 36 / 60
    assert report.text().startswith(f"held a still for {held:.1f} s, 91 flips at 60 Hz, 0 dropped")
