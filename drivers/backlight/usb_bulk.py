"""A USB device's bulk endpoints as a backlight transport, through pyusb (libusb)."""

from __future__ import annotations

import errno
import time
from typing import Any

from hwdisplay.drivers.backlight.transport_base import Transport, TransportLost, TransportTimeout

from hwdisplay.errors import DeviceError

UDEV_RULE = "drivers/udev/99-hwdisplay-backlight.rules"
"""The udev rule that gives users access to the controller (a permission error points to it)."""


class USBTransport(Transport):
    """A USB device's bulk OUT endpoint (bulk IN for replies, if it has one), through pyusb.

    Parameters
    ----------
    backend : usb.backend.IBackend, optional
        pyusb backend; None picks libusb. Tests pass a fake one.
    """

    def __init__(self, url: str, vid: int, pid: int, *, backend: Any = None, write_timeout: float = 0.5,
                 read_timeout: float = 0.01):
        self.url = url
        self.vid, self.pid = vid, pid
        self.backend = backend
        self.write_timeout = write_timeout
        self.read_timeout = read_timeout
        self._dev: Any = None
        self._intf: int | None = None
        self._ep_out: Any = None
        self._ep_in: Any = None
        self._open()

    @property
    def id(self) -> str:
        return f"{self.vid:04x}:{self.pid:04x}"

    @property
    def replies(self) -> bool:  # type: ignore[override]
        return self._ep_in is not None

    def _permission_hint(self) -> str:
        return (f"permission denied on USB device {self.id}: install the udev rule {UDEV_RULE} "
                "(see drivers/README.md, 'LED backlight') and re-plug the controller")

    def _open(self) -> None:
        import usb.core
        import usb.util

        try:
            dev = usb.core.find(idVendor=self.vid, idProduct=self.pid, backend=self.backend)
        except usb.core.NoBackendError:
            raise DeviceError(f"backlight {self.url}: no USB backend (apt-get install libusb-1.0-0)") from None
        except usb.core.USBError as error:
            raise DeviceError(f"backlight {self.url}: cannot list USB devices ({error})") from None
        if dev is None:
            raise DeviceError(f"backlight {self.url}: no USB device {self.id} is connected")
        try:
            try:
                cfg = dev.get_active_configuration()
            except usb.core.USBError as error:
                if error.errno == errno.EACCES:
                    raise
                dev.set_configuration()
                cfg = dev.get_active_configuration()
            chosen = None
            for intf in cfg:
                eps = list(intf)
                out = [e for e in eps if usb.util.endpoint_type(e.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK
                       and usb.util.endpoint_direction(e.bEndpointAddress) == usb.util.ENDPOINT_OUT]
                if out:
                    inn = [e for e in eps if usb.util.endpoint_type(e.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK
                           and usb.util.endpoint_direction(e.bEndpointAddress) == usb.util.ENDPOINT_IN]
                    chosen = (intf, out[0], inn[0] if inn else None)
                    break
            if chosen is None:
                raise DeviceError(f"backlight {self.url}: USB device {self.id} has no bulk OUT endpoint")
            intf, self._ep_out, self._ep_in = chosen
            number = intf.bInterfaceNumber
            try:
                if dev.is_kernel_driver_active(number):
                    dev.detach_kernel_driver(number)
            except (NotImplementedError, usb.core.USBError):
                pass  # not on this OS / backend; claiming below says whether it is free
            usb.util.claim_interface(dev, number)
        except usb.core.USBError as error:
            usb.util.dispose_resources(dev)
            if error.errno == errno.EACCES:
                raise DeviceError(f"backlight {self.url}: {self._permission_hint()}") from None
            raise DeviceError(f"backlight {self.url}: cannot open USB device {self.id} ({error})") from None
        self._dev, self._intf = dev, number

    def _lost(self, error: Exception) -> TransportLost:
        return TransportLost(f"backlight {self.url}: USB device {self.id} lost ({error})")

    def write(self, data: bytes) -> None:
        import usb.core

        if self._dev is None:
            raise TransportLost(f"backlight {self.url} is closed")
        view = memoryview(bytes(data))
        timeout_ms = max(1, int(self.write_timeout * 1000))
        try:
            while len(view):
                written = self._dev.write(self._ep_out.bEndpointAddress, view, timeout_ms)
                if written <= 0:
                    raise TransportTimeout(f"backlight {self.url}: USB device {self.id} took no bytes")
                view = view[written:]
        except usb.core.USBTimeoutError:
            raise TransportTimeout(f"backlight {self.url}: USB write timed out after {self.write_timeout} s") \
                from None
        except usb.core.USBError as error:
            raise self._lost(error) from None

    def read(self, max_bytes: int = 4096) -> bytes:
        import usb.core

        if self._dev is None:
            raise TransportLost(f"backlight {self.url} is closed")
        if self._ep_in is None:
            time.sleep(self.read_timeout)
            return b""
        packet = max(1, int(self._ep_in.wMaxPacketSize))
        size = -(-max(max_bytes, packet) // packet) * packet  # whole packets: a short buffer overflows
        try:
            data = self._dev.read(self._ep_in.bEndpointAddress, size, max(1, int(self.read_timeout * 1000)))
        except usb.core.USBTimeoutError:
            return b""
        except usb.core.USBError as error:
            raise self._lost(error) from None
        return bytes(data)

    def close(self) -> None:
        import usb.util

        dev, self._dev = self._dev, None
        if dev is None:
            return
        try:
            usb.util.release_interface(dev, self._intf)
        except Exception:  # noqa: BLE001 - an unplugged device cannot be released; its handle is freed below
            pass
        try:
            usb.util.dispose_resources(dev)
        except Exception:  # noqa: BLE001
            pass

    def reopen(self) -> None:
        self.close()
        self._open()

    def describe(self) -> str:
        return f"USB {self.id}"
