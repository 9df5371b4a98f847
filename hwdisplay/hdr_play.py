"""Playing an HDR result (``hwdisplay hdr synth``) on a prototype's LCD and LED backlight.

An HDR result directory holds, per animation frame ``f``, the LCD transmittance ``ξ_f`` and the LED levels
``ξ_b,f`` of the dual modulation ``L_f = ξ_f ⊙ (H ξ_b,f)`` (Sec. 5.4, Eq. 11); it is read by
:func:`hwdisplay.io.hdr_results.read_hdr_result` (its layout there).

:func:`play_result` checks the result against the prototype (the LCD panel's resolution, the LED count),
opens the backlight *before* any frame is shown (so an unreachable port is a clear ``DeviceError``), and
plays it with :func:`hwdisplay.drivers.hdr_loop.play_hdr` on the live panels or the headless virtual panel.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from hwdisplay.drivers.backlight.driver import BacklightDriver
from hwdisplay.drivers.backlight.network import check_pairing
from hwdisplay.drivers.backlight.protocol import check_protocol
from hwdisplay.drivers.backlight.transport import default_baudrate, parse_transport_url
from hwdisplay.drivers.hdr_loop import HdrFlip, HdrPlayback, frame_hold, play_hdr
from hwdisplay.drivers.loop import check_frames
from hwdisplay.drivers.prototype import BacklightSpec, PanelSpec, Prototype, load_prototype
from hwdisplay.errors import DeviceError, InputError
from hwdisplay.io.hdr_results import HdrResult, read_hdr_result

__all__ = ["HdrResult", "check_play_options", "open_backlight", "play_result", "read_hdr_result"]

def check_play_options(prototype: str | Path | Prototype | None, backlight_url: str | None = None,
                       protocol: str | None = None, frames: int | None = None,
                       frame_rate: float | None = None) -> None:
    """Check ``hdr play``'s options before anything is solved, read or opened.

    Parameters
    ----------
    prototype
        The prototype (or its file; loaded here); ``None``: the virtual one (its backlight URL ``virtual``).
    backlight_url, protocol
        The backlight's URL and protocol (``None``: the prototype's).
    frames, frame_rate
        Frames to show (a positive integer) and frames per second (finite, at least
        :data:`hwdisplay.drivers.hdr_loop.MIN_FRAME_RATE`).

    Raises
    ------
    InputError
        Naming the field (or the prototype file) that is wrong.
    """
    check_frames(frames)
    if frame_rate is not None:
        frame_hold(1.0, frame_rate)  # its range check, before any work
    if protocol is not None:
        check_protocol(protocol)
    url, where, wire = backlight_url, "backlight_url", protocol or "native"
    if prototype is not None:
        loaded = prototype if isinstance(prototype, Prototype) else load_prototype(prototype)
        if loaded.backlight is None:
            raise InputError(f"{loaded.source or 'prototype'}: has no [backlight] table (an HDR display needs one)")
        wire = protocol or loaded.backlight.protocol
        if url is None:
            url, where = loaded.backlight.url, f"{loaded.source or 'prototype'} [backlight].url"
    if url is not None:
        try:
            parse_transport_url(url)  # as open_transport will, without opening it
            check_pairing(wire, url)  # a UDP protocol on udp://, a serial one on a byte stream
        except InputError as error:
            raise InputError(f"{where}: {error}", field="backlight_url" if where == "backlight_url" else None) from None


def check_devices(prototype: str | Path | Prototype | None, backlight_url: str | None, protocol: str | None,
                  virtual: bool) -> None:
    """Reach the devices a playback needs before long work (``hdr play FRAMES`` solves first).

    A live LCD needs a display; the backlight is opened and closed again: with a prototype through
    :func:`open_backlight` (for the native protocol HELLO is answered and the LED count checked), without one
    (``--virtual --backlight URL``: the LED grid is the result's, not known yet) its port alone.

    Raises
    ------
    DeviceError
        If there is no display for live panels, or the backlight cannot be reached (the message names it).
    InputError
        As :func:`open_backlight`.
    """
    from hwdisplay.drivers.backlight.transport import open_transport
    from hwdisplay.drivers.gl import require_display

    if not virtual:
        require_display()
    if prototype is None:
        if backlight_url is not None and backlight_url.strip() != "virtual":
            open_transport(backlight_url, baudrate=default_baudrate(protocol or "native")).close()
        return
    loaded = prototype if isinstance(prototype, Prototype) else load_prototype(prototype)
    driver = open_backlight(loaded.backlight, backlight_url, protocol)
    if driver is not None:
        driver.close()


def open_backlight(spec: BacklightSpec, url_override: str | None = None,
                   protocol_override: str | None = None) -> BacklightDriver | None:
    """Open the prototype's LED backlight, before playback.

    Parameters
    ----------
    spec
        The prototype's ``[backlight]`` table.
    url_override, protocol_override
        ``--backlight URL`` and ``--protocol NAME``, replacing the table's ``url`` and ``protocol``.

    Returns
    -------
    BacklightDriver or None
        The driver (LED count ``columns × rows``, the table's power caps ``max_total`` and ``max_per_led``; a
        serial port at the URL's ``?baudrate=``, else the table's ``baudrate``, else the protocol's customary
        rate), its HELLO answered for the native protocol; ``None`` for ``virtual`` (levels are only recorded).

    Raises
    ------
    InputError
        If the URL cannot be parsed, the protocol is unknown, cannot carry the LED count or is not carried by
        the URL's transport (a UDP protocol needs ``udp://``, which carries only those).
    DeviceError
        If the port or USB device cannot be reached or opened, or (native) the device does not answer or
        has another LED count; the message names the URL.
    """
    from hwdisplay.drivers.backlight.protocol import make_protocol
    from hwdisplay.drivers.backlight.transport import open_transport

    url = (url_override if url_override is not None else spec.url).strip()
    protocol = protocol_override if protocol_override is not None else spec.protocol
    check_protocol(protocol)
    if url == "virtual":
        return None
    check_pairing(protocol, url)
    try:
        wire = make_protocol(protocol, spec.led_count, url)
    except ValueError as error:  # before the port is opened: nothing to close
        raise InputError(f"backlight {url}: {error}") from None
    transport = open_transport(url, baudrate=spec.baudrate or default_baudrate(protocol))
    try:
        return BacklightDriver(transport, wire, spec.led_count, max_total=spec.max_total,
                               max_per_led=spec.max_per_led)
    except DeviceError as error:
        message = str(error)
        if url not in message and transport.describe() not in message:
            message = f"backlight {url}: {message}"
        raise type(error)(message) from None


def _virtual_prototype(result: HdrResult, refresh_hz: float = 60.0) -> Prototype:
    """A prototype with one LCD panel of the result's size and its LED grid (``hdr play --virtual`` alone)."""
    w, h = result.lcd_size
    grid = result.led_grid or (result.leds.shape[1], 1)
    return Prototype([PanelSpec("lcd", (w, h), refresh_hz)], name="virtual",
                     backlight=BacklightSpec(leds=grid, url="virtual", lcd="lcd"))


def check_result(result: HdrResult, prototype: Prototype) -> None:
    """Raise ``InputError`` unless the result fits the prototype: the LCD panel's resolution and the LED count
    (and grid, where the result names it)."""
    where = prototype.source or "prototype"
    spec = prototype.backlight
    if spec is None:
        raise InputError(f"{where}: has no [backlight] table (an HDR display needs one)")
    lcd = prototype.lcd
    if result.lcd_size != lcd.resolution:
        raise InputError(f"{where}: the LCD panel {lcd.name!r} is {lcd.width}x{lcd.height} but the result's LCD "
                         f"frames are {result.lcd_size[0]}x{result.lcd_size[1]} (synthesize for the panel)")
    k = result.leds.shape[1]
    if k != spec.led_count:
        raise InputError(f"{where}: the backlight has {spec.led_count} LEDs ({spec.columns} x {spec.rows}) but the "
                         f"result has {k} LEDs per frame")
    if result.led_grid is not None and result.led_grid != spec.leds:
        raise InputError(f"{where}: the backlight's LED grid is {spec.columns} x {spec.rows} but the result's is "
                         f"{result.led_grid[0]} x {result.led_grid[1]}")


@contextmanager
def held_backlight(driver: BacklightDriver | None) -> Iterator[BacklightDriver | None]:
    """Hold ``driver`` over a playback: closed (the LEDs blanked) when the block ends, also by an error or
    Ctrl-C; a device error of closing it after another error is dropped (the first is the one to report)."""
    try:
        yield driver
    except BaseException:
        if driver is not None:
            try:
                driver.close()
            except DeviceError:
                pass
        raise
    if driver is not None:
        driver.close()


def play_result(result_dir: str | Path, prototype_path: str | Path | None, backlight_url: str | None = None,
                protocol: str | None = None, virtual: bool = False, frames: int | None = None, loop: bool = False,
                frame_rate: float | None = None, *, clock: str = "realtime",
                on_flip: Callable[[HdrFlip], None] | None = None,
                notify: Callable[[str], None] | None = None) -> HdrPlayback:
    """Play an HDR result on a prototype: the LCD frames on its LCD panel, the LED levels on its backlight.

    Parameters
    ----------
    result_dir
        The HDR result directory (see the module docstring).
    prototype_path
        The prototype file, with a ``[backlight]`` table. ``None`` is allowed with ``virtual``: one LCD panel
        of the result's size at 60 Hz and a virtual backlight of its LED grid.
    backlight_url, protocol
        Override the table's ``url`` and ``protocol`` (``virtual``: record the levels only).
    virtual
        Show the LCD on the headless virtual panel (OSMesa, simulated vblank) instead of the monitors; its loop
        waits for the link to take each LED frame (``wait_for_link`` of :func:`hwdisplay.drivers.hdr_loop.play_hdr`).
    frames, loop, frame_rate
        As :func:`hwdisplay.drivers.hdr_loop.play_hdr`; on live panels a still result (one frame) without ``frames`` is
        held until Esc/Q.
    clock
        Virtual panel only: ``realtime`` (the vblank clock follows the wall clock) or ``simulated``.
    on_flip
        Called after every flip.
    notify
        Gets the loop's lines for the operator (the key hint, pauses: :func:`hwdisplay.drivers.hdr_loop.play_hdr`).

    Returns
    -------
    HdrPlayback
        What was shown.

    Raises
    ------
    InputError
        If the result is malformed or does not fit the prototype (both sizes or counts are named).
    DeviceError
        If the backlight cannot be opened (before any frame is shown) or a device fails mid-run (the LEDs
        are then blanked and the windows closed).
    """
    from hwdisplay.drivers.panels import LiveOutput, VirtualOutput
    from hwdisplay.drivers.timing import VblankClock, check_clock

    check_clock(clock)
    if prototype_path is None and not virtual:
        raise InputError("prototype is needed for the real panels (or virtual)", field=("prototype", "virtual"))
    loaded = None if prototype_path is None else load_prototype(prototype_path)
    check_play_options(loaded, backlight_url, protocol, frames, frame_rate)
    result = read_hdr_result(result_dir)
    if not virtual and frames is None and result.leds.shape[0] == 1:
        loop = True  # a still is held on live panels until Esc/Q (as play holds a light field)
    prototype = _virtual_prototype(result) if loaded is None else loaded
    check_result(result, prototype)
    if loaded is not None:  # a result made for a prototype's LCD plays on that LCD only
        from hwdisplay.geometry import check_hdr_result_geometry

        check_hdr_result_geometry(loaded, result_dir)
    spec = prototype.backlight
    driver = open_backlight(spec, backlight_url, protocol)
    try:
        if virtual:
            output = VirtualOutput(prototype, 2, VblankClock(prototype.refresh_hz, clock == "realtime"))
        else:
            output = LiveOutput(prototype, 2)
    except BaseException:
        if driver is not None:
            driver.close()
        raise
    with output, held_backlight(driver):  # what this opened it closes: the LEDs blanked first, then the windows
        report = play_hdr(output, result.lcd, result.leds, driver, lcd_panel=spec.lcd, frames=frames, loop=loop,
                          frame_rate=frame_rate, on_flip=on_flip, notify=notify, wait_for_link=virtual)
        report.backend = getattr(output, "backend", "") if virtual else "live"
    report.driver_stats = None if driver is None else driver.stats  # after closing: every frame resolved
    return report
