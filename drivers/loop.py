"""The output loop: cycle the M subframes of each perceived frame on every panel at the refresh rate.

At every refresh the loop shows one position ``k`` of the subframe sequence (frame ``f = k // M``,
subframe ``m = k mod M``, looping over the frames) on all panels at once, presents it, and stamps the flip
in a :class:`~hwdisplay.drivers.timing.TimingRecord`. Subframes are made resident one frame ahead, in two banks of
M texture slots, so a frame change never uploads more than one subframe per refresh and pausing on a
subframe never overwrites it.

Keys: Esc or Q quits (always, as do Ctrl-C and SIGTERM), Space pauses on the current subframe (the panels
keep refreshing it, e.g. to photograph it), Right or N steps one subframe while paused. The loop says so
through ``notify`` (one line each: :data:`KEY_HINT` at the start, every pause, resume and step); the flips
made while paused are marked as such in the timing record, which leaves them out of its statistics.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import moderngl
import numpy as np
from hwdisplay.drivers.panels import PanelOutput
from hwdisplay.drivers.sequence import SubframeSequence
from hwdisplay.drivers.timing import TimingRecord

from hwdisplay.errors import DeviceError, InputError

#: The keys :func:`play` handles, as the one line shown when it starts.
KEY_HINT = "Esc/Q quit, Space pause/resume, Right/N step one subframe while paused"


@dataclass
class Flip:
    """One presented refresh.

    Attributes
    ----------
    index
        Flip number, from 0.
    position
        Position ``k`` in the subframe sequence (not wrapped; pausing repeats it).
    frame, subframe
        What every panel showed.
    timestamp
        When it was presented (seconds).
    scanned
        On the virtual panel: the 8-bit images read back from each panel; else ``None``.
    """

    index: int
    position: int
    frame: int
    subframe: int
    timestamp: float
    scanned: dict[str, np.ndarray] | None


def play(output: PanelOutput, sequence: SubframeSequence, frames: int | None = None,
         on_flip: Callable[[Flip], None] | None = None, notify: Callable[[str], None] | None = None
         ) -> TimingRecord:
    """Present ``sequence`` on ``output`` until ``frames`` perceived frames were shown (``None``: until
    quit), looping over the sequence's frames.

    Parameters
    ----------
    output
        The panels (live or virtual), already open.
    sequence
        The subframes, one layer per panel name.
    frames
        Perceived frames to show, i.e. ``frames × M`` subframe positions.
    on_flip
        Called after every flip (recording, observers, fault injection).
    notify
        Called with one line for the operator: :data:`KEY_HINT` before the first flip, then a line for
        every pause, resume and step (the live commands print them).

    Returns
    -------
    TimingRecord
        The timestamps of all flips, those made while paused marked.

    Raises
    ------
    DeviceError
        If the GL output fails mid-run (the caller's ``with output`` then restores the desktop).
    """
    output.prototype.check_layers(sequence.shapes)  # every panel has a layer of its resolution
    if frames is not None and frames < 1:
        raise InputError(f"--frames must be at least 1, got {frames}")
    rank = sequence.rank
    if 2 * rank > output.slots:
        raise ValueError(f"output has {output.slots} slots, the loop needs 2 M = {2 * rank}")
    total = None if frames is None else frames * rank
    record = TimingRecord(output.refresh_hz)

    def slot(k: int) -> int:
        return (k // rank) % 2 * rank + k % rank

    def upload(k: int) -> None:
        f, m = sequence.position(k)
        output.upload(slot(k), (f, m), {name: sequence.get(name, f, m) for name in sequence.names})

    def say(line: str) -> None:
        if notify is not None:
            notify(line)

    try:
        for k in range(rank):
            upload(k)
        say(KEY_HINT)
        k, flips, paused = 0, 0, False
        while total is None or k < total:
            step = False
            for key in output.keys():
                if key in ("escape", "q"):
                    return record
                if key == "space":
                    paused = not paused
                    f, m = sequence.position(k)
                    say(f"paused on frame {f}, subframe {m} (Space resumes, Right/N steps)" if paused
                        else f"resumed at frame {f}, subframe {m}")
                elif key in ("right", "n"):
                    step = paused
                    f, m = sequence.position(k + 1)
                    say(f"step to frame {f}, subframe {m}" if paused else "Right/N steps only while paused (Space)")
            output.show(slot(k))
            presented = output.flip()
            record.flip(presented.timestamp, paused)
            f, m = sequence.position(k)
            if on_flip is not None:
                on_flip(Flip(flips, k, f, m, presented.timestamp, presented.scanned))
            flips += 1
            upload(k + rank)  # the same subframe of the next frame, into the other bank
            if not paused or step:
                k += 1
        return record
    except KeyboardInterrupt:  # Ctrl-C (or SIGTERM, see hwdisplay.cli) quits like Esc
        return record
    except moderngl.Error as error:
        raise DeviceError(f"panel output failed at flip {len(record.timestamps)}: {error}") from None
