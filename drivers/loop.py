"""The output loop: what a program shows, one position per refresh (or held a few), on every panel at once.

One loop serves every playback: the light field's subframes (:func:`play`: position ``k`` is frame
``f = k // M``, subframe ``m = k mod M``, looping over the frames) and the HDR display's animation frames
(:mod:`hwdisplay.drivers.hdr_loop`: position ``k`` is a frame, held for a number of refreshes). A program
(:class:`Program`) says what each position shows; the loop owns the rest:

* banks: positions are made resident one bank ahead, in two banks of ``rank`` texture slots (M for the light
  field, 1 for HDR), so a position change never uploads more than one position per refresh and pausing on a
  position never overwrites it;
* keys: Esc or Q quits (always, as do Ctrl-C and SIGTERM, unless the caller lets a Ctrl-C through), Space pauses
  on the current position (the panels keep refreshing it, e.g. to photograph it), Right or N steps one position
  while paused (where the program allows it). The loop says so through ``notify`` (one line each: the
  program's key hint at the start, every pause, resume and step); the flips made while paused are marked as
  such in the timing record, which leaves them out of its statistics;
* the flip, stamped in a :class:`~hwdisplay.drivers.timing.TimingRecord`, and hooks around it: before-flip
  hooks (a backlight submits its levels there), :meth:`OutputLoop.call_on_flip` (once, right after the next
  flip: PsychoPy's ``Window.callOnFlip``, the HDR LED latch) and :meth:`OutputLoop.on_flip` (after every flip:
  recording, observers, fault injection);
* error mapping: a GL failure mid-run is a :class:`~hwdisplay.errors.DeviceError` naming the flip.

The loop closes nothing: the output (and a backlight driver) belong to whoever opened them, who closes them
(``with output:``), also after an error.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import moderngl
import numpy as np
from hwdisplay.drivers.panels import PanelOutput
from hwdisplay.drivers.sequence import SubframeSequence
from hwdisplay.drivers.timing import TimingRecord

from hwdisplay.errors import DeviceError, InputError

#: The keys :func:`play` handles, as the one line shown when it starts.
KEY_HINT = "Esc/Q quit, Space pause/resume, Right/N step one subframe while paused"


class Program(Protocol):
    """What the loop shows: the images of each position and how long each is held.

    Attributes
    ----------
    rank
        Positions per bank: the loop keeps ``2 × rank`` slots resident and uploads position ``k + rank``
        while ``k`` is shown.
    hold
        Refreshes each position is shown for; ``None``: the first position is held until quit.
    stepping
        Whether Right/N steps one position while paused.
    key_hint
        The line for the operator before the first flip.
    """

    rank: int
    hold: int | None
    stepping: bool
    key_hint: str

    def images(self, k: int) -> tuple[object, dict[str, np.ndarray]]:
        """Position ``k``'s key (equal keys: the same images, not uploaded again) and images, by panel name."""

    def where(self, k: int) -> str:
        """Position ``k`` for the operator, e.g. ``frame 2, subframe 1``."""


@dataclass
class Refresh:
    """One presented refresh, as the loop's hooks see it.

    Attributes
    ----------
    index
        Flip number, from 0.
    position
        Position ``k`` of the program (not wrapped; pausing repeats it).
    first
        Whether this is the first flip of its position.
    paused
        Whether the loop was paused at this flip.
    timestamp
        When it was presented (seconds).
    scanned
        On the virtual panel: the 8-bit images read back from each panel; else ``None``.
    """

    index: int
    position: int
    first: bool
    paused: bool
    timestamp: float
    scanned: dict[str, np.ndarray] | None


class OutputLoop:
    """The one output loop: ``program`` on ``output``, with hooks around every flip (see the module docstring).

    Parameters
    ----------
    output
        The panels (live or virtual), already open, with at least ``2 × program.rank`` slots; never closed here.
    program
        What to show.
    notify
        Called with one line for the operator: the key hint before the first flip, then a line for every
        pause, resume and step (the live commands print them).
    interrupt_quits
        ``True``: Ctrl-C (or SIGTERM, see :mod:`hwdisplay.cli`) quits like Esc; ``False``: it propagates.

    Attributes
    ----------
    record
        The timing record of every flip so far, those made while paused marked.
    """

    def __init__(self, output: PanelOutput, program: Program, notify: Callable[[str], None] | None = None,
                 interrupt_quits: bool = True) -> None:
        if 2 * program.rank > output.slots:
            raise ValueError(f"output has {output.slots} slot(s), the loop needs 2 M = {2 * program.rank}")
        self.output, self.program, self.notify = output, program, notify
        self.interrupt_quits = interrupt_quits
        self.record = TimingRecord(output.refresh_hz)
        self._before: list[Callable[[int, bool], None]] = []
        self._after: list[Callable[[Refresh], None]] = []
        self._once: list[tuple[Callable[..., Any], tuple]] = []

    def before_flip(self, hook: Callable[[int, bool], None]) -> None:
        """Call ``hook(position, first)`` before every flip, in the order registered."""
        self._before.append(hook)

    def on_flip(self, hook: Callable[[Refresh], None]) -> None:
        """Call ``hook(refresh)`` right after every flip, in the order registered (after :meth:`call_on_flip`'s)."""
        self._after.append(hook)

    def call_on_flip(self, function: Callable[..., Any], *args: Any) -> None:
        """Call ``function(*args)`` once, right after the next flip (PsychoPy's ``Window.callOnFlip``)."""
        self._once.append((function, args))

    def _slot(self, k: int) -> int:
        """The texture slot of position ``k``: bank ``(k // rank) mod 2``."""
        rank = self.program.rank
        return (k // rank) % 2 * rank + k % rank

    def _upload(self, k: int) -> None:
        key, images = self.program.images(k)
        self.output.upload(self._slot(k), key, images)

    def _say(self, line: str) -> None:
        if self.notify is not None:
            self.notify(line)

    def _keys(self, k: int, paused: bool) -> tuple[bool, bool, bool]:
        """The keys pressed since the last flip, at position ``k``: ``(quit, paused, step)``."""
        step = False
        stepping = self.program.stepping
        for key in self.output.keys():
            if key in ("escape", "q"):
                return True, paused, False
            if key == "space":
                paused = not paused
                where = self.program.where(k)
                self._say(f"paused on {where} (Space resumes{', Right/N steps' if stepping else ''})" if paused
                          else f"resumed at {where}")
            elif key in ("right", "n") and stepping:
                step = paused
                self._say(f"step to {self.program.where(k + 1)}" if paused
                          else "Right/N steps only while paused (Space)")
        return False, paused, step

    def _present(self, k: int, first: bool, paused: bool, total: int | None) -> None:
        """Show position ``k``, flip, run the hooks; on its first flip, upload the position one bank ahead."""
        for hook in self._before:
            hook(k, first)
        self.output.show(self._slot(k))
        presented = self.output.flip()
        once, self._once = self._once, []
        for function, args in once:
            function(*args)
        self.record.flip(presented.timestamp, paused)
        refresh = Refresh(len(self.record.timestamps) - 1, k, first, paused, presented.timestamp, presented.scanned)
        for hook in self._after:
            hook(refresh)
        ahead = k + self.program.rank
        if first and (total is None or ahead < total):
            self._upload(ahead)  # the same place of the next bank, while this one is shown

    def run(self, positions: int | None = None) -> TimingRecord:
        """Show ``positions`` positions (``None``: until quit), each for ``program.hold`` refreshes.

        Returns
        -------
        TimingRecord
            :attr:`record`: the timestamps of all flips, those made while paused marked.

        Raises
        ------
        DeviceError
            If the GL output fails mid-run (the caller's ``with output`` then restores the desktop).
        """
        hold = self.program.hold
        try:
            for k in range(self.program.rank):
                self._upload(k)
            self._say(self.program.key_hint)
            k, held, paused = 0, 0, False
            while positions is None or k < positions:
                quit_now, paused, step = self._keys(k, paused)
                if quit_now:
                    break
                self._present(k, held == 0, paused, positions)
                held += 1
                if step or (not paused and hold is not None and held >= hold):
                    k, held = k + 1, 0
        except KeyboardInterrupt:  # Ctrl-C (or SIGTERM, see hwdisplay.cli) quits like Esc
            if not self.interrupt_quits:
                raise
        except moderngl.Error as error:
            raise DeviceError(f"panel output failed at flip {len(self.record.timestamps)}: {error}") from None
        return self.record


@dataclass
class Flip(Refresh):
    """One presented refresh of a light field's subframes: the :class:`Refresh` and what it showed.

    Attributes
    ----------
    frame, subframe
        What every panel showed (position ``k`` wrapped over the sequence).
    """

    frame: int
    subframe: int


class Subframes:
    """The light field's program: position ``k`` is subframe ``k mod M`` of frame ``k // M`` (wrapped), one
    refresh each, on every panel of ``sequence``."""

    hold = 1
    stepping = True
    key_hint = KEY_HINT

    def __init__(self, sequence: SubframeSequence) -> None:
        self.sequence = sequence
        self.rank = sequence.rank

    def images(self, k: int) -> tuple[object, dict[str, np.ndarray]]:
        """``(frame, subframe)`` and every panel's layer of it."""
        f, m = self.sequence.position(k)
        return (f, m), {name: self.sequence.get(name, f, m) for name in self.sequence.names}

    def where(self, k: int) -> str:
        """``frame f, subframe m``."""
        f, m = self.sequence.position(k)
        return f"frame {f}, subframe {m}"

    def flip(self, refresh: Refresh) -> Flip:
        """The refresh as the light field's :class:`Flip`."""
        f, m = self.sequence.position(refresh.position)
        return Flip(**vars(refresh), frame=f, subframe=m)


def check_frames(frames: int | None) -> None:
    """Refuse a count of frames to show that is not a positive integer (``None``: no count, until quit); the one
    check of every playback's ``frames``, made before any work.

    Raises
    ------
    InputError
        Naming the field ``frames`` and its value.
    """
    if frames is not None and (isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1):
        raise InputError(f"frames must be at least 1, got {frames!r}", field="frames")


def play(output: PanelOutput, sequence: SubframeSequence, frames: int | None = None,
         on_flip: Callable[[Flip], None] | None = None, notify: Callable[[str], None] | None = None
         ) -> TimingRecord:
    """Present ``sequence`` on ``output`` until ``frames`` perceived frames were shown (``None``: until
    quit), looping over the sequence's frames, on :class:`OutputLoop`.

    Parameters
    ----------
    output
        The panels (live or virtual), already open (and left open: the caller closes them).
    sequence
        The subframes, one layer per panel name.
    frames
        Perceived frames to show, i.e. ``frames × M`` subframe positions.
    on_flip
        Called after every flip (recording, observers, fault injection).
    notify
        As :class:`OutputLoop`: :data:`KEY_HINT`, then a line for every pause, resume and step.

    Returns
    -------
    TimingRecord
        The timestamps of all flips, those made while paused marked.
    """
    output.prototype.check_layers(sequence.shapes)  # every panel has a layer of its resolution
    check_frames(frames)
    program = Subframes(sequence)
    loop = OutputLoop(output, program, notify)
    if on_flip is not None:
        loop.on_flip(lambda refresh: on_flip(program.flip(refresh)))
    return loop.run(None if frames is None else frames * sequence.rank)
