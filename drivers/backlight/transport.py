"""Byte transports to an LED backlight controller: serial ports (and pyserial's URLs), USB bulk, in-memory.

``open_transport(url)`` parses where the controller is and opens it; a port or device that cannot be
reached raises :class:`~hwdisplay.errors.DeviceError` naming it, before any playback, and a URL that cannot
be parsed raises :class:`~hwdisplay.errors.InputError`.

| URL | transport |
| --- | --- |
| ``serial:///dev/ttyACM0``, ``/dev/ttyACM0``, ``COM3`` | a serial port (USB CDC-ACM controllers, Arduino); |
| ``/dev/ttyUSB0?baudrate=115200`` | the same at a given rate (default: the protocol's, :func:`default_baudrate`) |
| ``loop://`` | pyserial's loopback: what is written is read back |
| ``socket://host:port``, ``rfc2217://host:port`` | a serial port behind a TCP server (ser2net, ESP bridges) |
| ``usb:VID:PID`` (hex: ``usb:16c0:05dc``), ``usb`` | a USB bulk OUT endpoint (bulk IN for replies), through pyusb |
| ``udp://host:port`` | UDP datagrams to a network LED controller (WLED, DDP, TPM2.NET: ``network.py``) |
| ``udp://host:port?timeout=S`` | the same, WLED's realtime timeout byte S seconds (0 … 255; drgb, dnrgb) |
| ``virtual`` | in memory: records the bytes written, answers nothing (dry runs without a device) |

Every transport has the same small interface (:class:`Transport`, :mod:`.transport_base`): ``write`` raises
:class:`TransportTimeout` when the device stops taking bytes and :class:`TransportLost` when it is gone
(unplugged); ``read`` returns what has arrived within a short timeout; ``reopen`` opens the same device again
after a replug. This module opens the transport a URL names and gathers the public names of
:mod:`.transport_base`, :mod:`.address` (URL parsing), :mod:`.serial_port` and :mod:`.usb_bulk`.
"""

from __future__ import annotations

from typing import Any

from hwdisplay.drivers.backlight.address import (
    CUSTOMARY_BAUDRATES,
    DEFAULT_BAUDRATE,
    DEFAULT_VID_PID,
    TransportAddress,
    default_baudrate,
    parse_transport_url,
    parse_vid_pid,
)
from hwdisplay.drivers.backlight.serial_port import SerialTransport
from hwdisplay.drivers.backlight.transport_base import Transport, TransportLost, TransportTimeout, VirtualTransport
from hwdisplay.drivers.backlight.usb_bulk import UDEV_RULE, USBTransport

__all__ = [
    "CUSTOMARY_BAUDRATES", "DEFAULT_BAUDRATE", "DEFAULT_VID_PID", "UDEV_RULE", "SerialTransport", "Transport",
    "TransportAddress", "TransportLost", "TransportTimeout", "USBTransport", "VirtualTransport", "default_baudrate",
    "open_transport", "parse_transport_url", "parse_vid_pid",
]


def open_transport(url: str, *, vid_pid: tuple[int, int] | str | None = None, baudrate: int = DEFAULT_BAUDRATE,
                   write_timeout: float = 0.5, read_timeout: float = 0.01, usb_backend: Any = None) -> Transport:
    """Open the backlight controller at ``url`` (see the module's table; parsed by :func:`parse_transport_url`).

    Parameters
    ----------
    url : str
        Where the controller is.
    vid_pid : (int, int) or str, optional
        The USB id for a bare ``usb`` URL; default :data:`DEFAULT_VID_PID` (a prototype names another id in
        its URL, ``usb:VID:PID``).
    baudrate, write_timeout, read_timeout
        Serial settings (a ``?baudrate=N`` in the URL wins over ``baudrate``); the timeouts (seconds) apply to
        USB and UDP too.
    usb_backend : usb.backend.IBackend, optional
        pyusb backend for ``usb:`` URLs (None: libusb).

    Raises
    ------
    InputError
        If ``url`` cannot be parsed.
    DeviceError
        If the port or device cannot be reached or opened (the message names it; for a USB permission error
        it points to the udev rule).
    """
    address = parse_transport_url(url, vid_pid)
    if address.kind == "virtual":
        return VirtualTransport(address.url)
    if address.kind == "usb":
        return USBTransport(address.url, address.vid, address.pid, backend=usb_backend, write_timeout=write_timeout,
                            read_timeout=read_timeout)
    if address.kind == "udp":
        from hwdisplay.drivers.backlight.network import UdpTransport  # it builds on this module

        return UdpTransport(address.url, address.host, address.udp_port, write_timeout=write_timeout,
                            read_timeout=read_timeout)
    return SerialTransport(address.url, address.port, baudrate=address.baudrate or baudrate,
                           write_timeout=write_timeout, read_timeout=read_timeout)
