"""Backlight transports: URL parsing, serial (loop://, a real pty), virtual, and USB through a fake pyusb backend."""

from __future__ import annotations

import array
import errno
import os
import socket
from types import SimpleNamespace

import numpy as np
import pytest
import usb.backend
import usb.core
from hwdisplay.drivers.backlight.driver import BacklightDriver
from hwdisplay.drivers.backlight.protocol import make_protocol
from hwdisplay.drivers.backlight.transport import (
    SerialTransport,
    TransportLost,
    TransportTimeout,
    USBTransport,
    VirtualTransport,
    open_transport,
    parse_vid_pid,
)

from hwdisplay.errors import DeviceError, InputError

# ---- a fake pyusb backend: one vendor-class device with a bulk OUT and (optionally) a bulk IN endpoint ----


class FakeUSBDevice:
    """What the fake backend enumerates: records bulk OUT bytes, answers bulk IN from ``to_host``."""

    def __init__(self, vid: int = 0x16C0, pid: int = 0x05DC, *, bulk_in: bool = True, bus: int = 1,
                 address: int = 7):
        self.vid, self.pid, self.bus, self.address = vid, pid, bus, address
        self.endpoints = [0x02] + ([0x81] if bulk_in else [])
        self.written = bytearray()
        self.transfers: list[bytes] = []
        self.to_host = bytearray()
        self.plugged = True
        self.denied = False  # open_device fails with EACCES (no udev rule)
        self.stalled = False  # bulk writes time out
        self.configuration = 1
        self.claimed: set[int] = set()
        self.opened = 0


def _usb_error(message: str, code: int) -> usb.core.USBError:
    return usb.core.USBError(message, None, code)


class FakeBackend(usb.backend.IBackend):
    """The methods of ``usb.backend.IBackend`` that ``usb.core`` calls to find, configure and transfer."""

    def __init__(self, *devices: FakeUSBDevice):
        self.devices = list(devices)

    def enumerate_devices(self):
        return [d for d in self.devices if d.plugged]

    def get_parent(self, dev):
        return None

    def get_device_descriptor(self, dev):
        return SimpleNamespace(bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0,
                               bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=dev.vid, idProduct=dev.pid,
                               bcdDevice=0x0100, iManufacturer=0, iProduct=0, iSerialNumber=0,
                               bNumConfigurations=1, address=dev.address, bus=dev.bus, port_number=1,
                               port_numbers=(1,), speed=3)

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(config)
        return SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=9 + 9 + 7 * len(dev.endpoints),
                               bNumInterfaces=1, bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80,
                               bMaxPower=250, extra_descriptors=[])

    def get_interface_descriptor(self, dev, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError((intf, alt, config))
        return SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0,
                               bNumEndpoints=len(dev.endpoints), bInterfaceClass=0xFF, bInterfaceSubClass=0,
                               bInterfaceProtocol=0, iInterface=0, extra_descriptors=[])

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0) or not 0 <= ep < len(dev.endpoints):
            raise IndexError(ep)
        return SimpleNamespace(bLength=7, bDescriptorType=5, bEndpointAddress=dev.endpoints[ep], bmAttributes=0x02,
                               wMaxPacketSize=64, bInterval=0, bRefresh=0, bSynchAddress=0, extra_descriptors=[])

    def open_device(self, dev):
        if not dev.plugged:
            raise _usb_error("No such device", errno.ENODEV)
        if dev.denied:
            raise _usb_error("Access denied (insufficient permissions)", errno.EACCES)
        dev.opened += 1
        return dev

    def close_device(self, dev_handle):
        dev_handle.claimed.clear()

    def set_configuration(self, dev_handle, config_value):
        dev_handle.configuration = config_value

    def get_configuration(self, dev_handle):
        return dev_handle.configuration

    def set_interface_altsetting(self, dev_handle, intf, altsetting):
        pass

    def claim_interface(self, dev_handle, intf):
        if not dev_handle.plugged:
            raise _usb_error("No such device", errno.ENODEV)
        dev_handle.claimed.add(intf)

    def release_interface(self, dev_handle, intf):
        dev_handle.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle, intf):
        return False

    def detach_kernel_driver(self, dev_handle, intf):
        pass

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        assert ep == 0x02 and intf in dev_handle.claimed and isinstance(data, array.array)
        if not dev_handle.plugged:
            raise _usb_error("No such device", errno.ENODEV)
        if dev_handle.stalled:
            raise usb.core.USBTimeoutError("Operation timed out", None, errno.ETIMEDOUT)
        chunk = data.tobytes()[:64]  # one packet per transfer: the transport must finish short writes
        dev_handle.written += chunk
        dev_handle.transfers.append(chunk)
        return len(chunk)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        assert ep == 0x81 and len(buff) % 64 == 0
        if not dev_handle.plugged:
            raise _usb_error("No such device", errno.ENODEV)
        if not dev_handle.to_host:
            raise usb.core.USBTimeoutError("Operation timed out", None, errno.ETIMEDOUT)
        n = min(len(buff), len(dev_handle.to_host))
        buff[:n] = array.array("B", dev_handle.to_host[:n])
        del dev_handle.to_host[:n]
        return n


# ---- URL parsing -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("url", ["", "   ", "ttyACM0", "serial://", "serial://?x=1", "loop://here", "socket://host",
                                 "socket://host:0", "socket://host:99999", "socket://:80", "rfc2217://a b:2217",
                                 "usb:", "usb:16c0", "usb:16c0:05dc:1", "usb:xyz:05dc", "usb:12345:1",
                                 "http://example.org", "virtual:1"])
def test_bad_url_syntax_is_an_input_error(url):
    with pytest.raises(InputError, match="backlight URL"):
        open_transport(url)


def test_vid_pid_parsing():
    assert parse_vid_pid("16c0:05DC") == (0x16C0, 0x05DC)
    with pytest.raises(InputError, match="VID:PID"):
        parse_vid_pid("16c0")


def test_each_scheme_reaches_its_transport():
    backend = FakeBackend(FakeUSBDevice(0x1209, 0xB1CE))
    assert isinstance(open_transport("virtual"), VirtualTransport)
    assert isinstance(open_transport("loop://"), SerialTransport)
    t = open_transport("usb:1209:b1ce", usb_backend=backend)
    assert isinstance(t, USBTransport) and (t.vid, t.pid) == (0x1209, 0xB1CE) and t.describe() == "USB 1209:b1ce"
    t.close()
    t = open_transport("usb", vid_pid="1209:b1ce", usb_backend=backend)
    assert t.describe() == "USB 1209:b1ce"
    t.close()
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        for url in (path, f"serial://{path}"):
            with open_transport(url) as t:
                assert isinstance(t, SerialTransport) and t.port_url == path and path in t.describe()
    finally:
        os.close(slave)
        os.close(master)


def test_socket_url_reaches_a_tcp_server():
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    try:
        with open_transport(f"socket://127.0.0.1:{port}", read_timeout=0.5) as t:
            conn, _ = server.accept()
            t.write(b"\xc9\xda")
            assert conn.recv(16) == b"\xc9\xda"
            conn.sendall(b"Ada\n")
            assert t.read(16) == b"Ada\n"
            conn.close()
    finally:
        server.close()


@pytest.mark.parametrize("scheme", ["socket", "rfc2217"])
def test_unreachable_tcp_port_is_a_device_error_naming_it(scheme):
    with socket.create_server(("127.0.0.1", 0)) as probe:
        port = probe.getsockname()[1]  # closed again below: nothing listens there
    url = f"{scheme}://127.0.0.1:{port}"
    with pytest.raises(DeviceError, match=url):
        open_transport(url)


def test_unreachable_serial_port_is_a_device_error_naming_it(tmp_path):
    missing = str(tmp_path / "ttyACM9")
    with pytest.raises(DeviceError, match="ttyACM9") as info:
        open_transport(missing)
    assert not isinstance(info.value, InputError)
    with pytest.raises(DeviceError, match=f"serial://{missing}"):
        open_transport(f"serial://{missing}")


# ---- serial ----------------------------------------------------------------------------------------------


def test_loop_round_trip():
    with open_transport("loop://") as t:
        assert t.read() == b""
        t.write(b"A\x5a\x01" * 100)
        got = b""
        while len(got) < 300:
            chunk = t.read(1000)
            assert chunk
            got += chunk
        assert got == b"A\x5a\x01" * 100
        assert t.read(10) == b""
        t.reopen()
        t.write(b"x")
        assert t.read(10) == b"x"
    with pytest.raises(TransportLost):
        t.write(b"closed")


def test_pty_write_and_read():
    master, slave = os.openpty()
    try:
        with open_transport(os.ttyname(slave), read_timeout=0.5) as t:
            t.write(bytes(range(256)))
            got = b""
            while len(got) < 256:
                got += os.read(master, 1024)
            assert got == bytes(range(256))  # raw: no newline translation, no echo
            os.write(master, b"\x5a\xa5\x80")
            assert t.read(2) == b"\x5a\xa5" and t.read(10) == b"\x80"
    finally:
        os.close(slave)
        os.close(master)


def test_pty_closed_by_the_device_is_transport_lost():
    master, slave = os.openpty()
    t = open_transport(os.ttyname(slave))
    os.close(slave)
    os.close(master)  # the device end goes away: the slave reads and writes fail with EIO
    with pytest.raises(TransportLost):
        for _ in range(100):
            t.write(b"\x00" * 64)
            t.read()
    t.close()


def test_write_timeout_on_a_device_that_stops_reading():
    master, slave = os.openpty()
    try:
        with open_transport(os.ttyname(slave), write_timeout=0.05) as t:
            with pytest.raises(TransportTimeout, match="timed out"):
                for _ in range(1000):  # nobody reads the master: the pty buffer fills
                    t.write(b"\x00" * 4096)
            assert isinstance(TransportTimeout("x"), DeviceError)
    finally:
        os.close(slave)
        os.close(master)


def test_a_write_timeout_says_how_many_bytes_went_out_and_a_whole_write_never_times_out():
    """A timeout means bytes were left over (pyserial's own write can time out after its last byte went out), and
    the message says how many of them the port took: what the reader then drains."""
    import re
    import time

    from ptys import drain

    master, slave = os.openpty()
    os.set_blocking(master, False)
    try:
        with open_transport(os.ttyname(slave), write_timeout=0.05) as t:
            whole = 0
            with pytest.raises(TransportTimeout) as caught:
                while True:  # nobody reads: each write goes out whole until the pty's buffer is full
                    t.write(bytes(range(251)) * 41)
                    whole += 1
            written, size = map(int, re.search(r"\((\d+) of (\d+) bytes written\)", str(caught.value)).groups())
            assert size == 251 * 41 and written < size
            got, deadline = drain(master), time.monotonic() + 2.0
            while len(got) < whole * size + written and time.monotonic() < deadline:  # the pty hands them on
                time.sleep(0.005)
                got += drain(master)
            time.sleep(0.02)
            got += drain(master)
            assert len(got) == whole * size + written and got == (bytes(range(251)) * 41 * (whole + 1))[:len(got)]
    finally:
        os.close(slave)
        os.close(master)


# ---- virtual ---------------------------------------------------------------------------------------------


def test_virtual_records_bytes():
    t = open_transport("virtual")
    assert not t.replies
    t.write(b"Ada")
    t.write(b"\x00\x01")
    assert t.writes == [b"Ada", b"\x00\x01"] and t.data == b"Ada\x00\x01" and t.read() == b""
    assert "2 writes, 5 bytes" in t.describe()
    t.connected = False
    with pytest.raises(TransportLost):
        t.write(b"x")
    with pytest.raises(DeviceError):
        t.reopen()
    t.connected = True
    t.reopen()
    t.write(b"x")
    assert t.data.endswith(b"x")


# ---- USB through the fake backend ------------------------------------------------------------------------


def test_usb_bulk_out_carries_exactly_the_bytes():
    dev = FakeUSBDevice()
    with open_transport("usb:16c0:05dc", usb_backend=FakeBackend(dev)) as t:
        assert t.replies and dev.claimed == {0}
        frame = make_protocol("native", 100).frame(np.arange(100, dtype=np.uint16) * 600, seq=7)
        t.write(frame)
        assert bytes(dev.written) == frame and len(dev.transfers) == 4  # 209 bytes in 64-byte packets
        assert t.read() == b""
        dev.to_host += b"\xa5\x5a\x80\x01\x00\x01\x00\x00"
        assert t.read(4096) == b"\xa5\x5a\x80\x01\x00\x01\x00\x00"
    assert dev.claimed == set()


def test_usb_device_without_bulk_in_does_not_reply():
    dev = FakeUSBDevice(bulk_in=False)
    with open_transport("usb:16c0:05dc", usb_backend=FakeBackend(dev), read_timeout=0.001) as t:
        assert not t.replies and t.read() == b""
        t.write(b"Ada")
        assert bytes(dev.written) == b"Ada"


def test_missing_usb_device_is_a_device_error_naming_it():
    backend = FakeBackend(FakeUSBDevice(0x16C0, 0x05DC))
    with pytest.raises(DeviceError, match="1209:b1ce"):
        open_transport("usb:1209:b1ce", usb_backend=backend)


def test_usb_permission_error_points_to_the_udev_rule():
    dev = FakeUSBDevice()
    dev.denied = True
    with pytest.raises(DeviceError, match=r"permission denied on USB device 16c0:05dc.*99-hwdisplay-backlight\.rules"):
        open_transport("usb:16c0:05dc", usb_backend=FakeBackend(dev))


def test_usb_unplug_timeout_and_replug():
    dev = FakeUSBDevice()
    t = open_transport("usb:16c0:05dc", usb_backend=FakeBackend(dev))
    dev.stalled = True
    with pytest.raises(TransportTimeout):
        t.write(b"x")
    dev.stalled = False
    dev.plugged = False
    with pytest.raises(TransportLost, match="16c0:05dc"):
        t.write(b"x")
    with pytest.raises(TransportLost):
        t.read()
    with pytest.raises(DeviceError, match="no USB device 16c0:05dc"):
        t.reopen()
    dev.plugged = True
    t.reopen()
    t.write(b"back")
    assert bytes(dev.written).endswith(b"back") and dev.opened == 2
    t.close()
    t.close()


def test_driver_over_usb_writes_the_encoded_frames():
    dev = FakeUSBDevice(bulk_in=False)
    transport = open_transport("usb:16c0:05dc", usb_backend=FakeBackend(dev), read_timeout=0.001)
    levels = np.array([0.0, 0.25, 1.0])
    with BacklightDriver(transport, make_protocol("tpm2", 3), 3, keepalive_s=60.0) as driver:
        driver.submit(levels)
        assert driver.flush(5.0)
    reference = make_protocol("tpm2", 3)
    assert bytes(dev.written) == reference.frame(np.array([0, 16384, 65535], np.uint16), 0) + reference.blank(0)
    assert bytes(dev.written[:8]) == b"\xc9\xda\x00\x09\x00\x00\x00\x40" and dev.claimed == set()
