"""LED backlight: protocols, transports, driver, emulator.

| module | concept |
| --- | --- |
| `PROTOCOL.md` | the wire protocols (native, Adalight, TPM2; DDP, DRGB, DNRGB, TPM2.NET), host and device behaviour |
| `protocol.py` | packet encoders (`make_protocol`, 8-bit dithering) and the native reply parser (`ReplyParser`) |
| `network.py` | the UDP protocols (DDP, WLED's DRGB/DNRGB, TPM2.NET, E1.31: a frame as datagrams), `UdpTransport` |
| `transport.py` | `open_transport`: serial ports and pyserial URLs, USB bulk (pyusb), `udp://`, `virtual` (dry runs) |
| `transport_base.py` | the `Transport` interface and its errors, `VirtualTransport` (in memory) |
| `address.py` | backlight URLs parsed (`parse_transport_url`), default baud rates and USB id |
| `serial_port.py`, `usb_bulk.py` | `SerialTransport` (pyserial), `USBTransport` (pyusb bulk endpoints) |
| `driver.py` | `BacklightDriver`: the sender thread (power cap, mailbox, ACKs, re-sends, keep-alive, reconnects) |
| `acks.py`, `link.py` | frames counted shown or lost from the ACKs; the link watchdog (HELLO, re-opens, BLANK) |
| `power.py`, `stats.py` | `power_cap` (float levels to uint16 drive levels); the driver's counters (`DriverStats`) |
| `emulator.py` | `DeviceEmulator`: the firmware's C core on a pty, faults, unplug/replug (tests without hardware) |
"""

from hwdisplay.drivers.backlight.driver import BacklightDriver, DriverStats, LedCountMismatch, open_driver, power_cap
from hwdisplay.drivers.backlight.emulator import DeviceEmulator
from hwdisplay.drivers.backlight.protocol import PROTOCOLS, Protocol, Reply, ReplyParser, make_protocol
from hwdisplay.drivers.backlight.transport import (
    Transport,
    TransportLost,
    TransportTimeout,
    USBTransport,
    VirtualTransport,
    open_transport,
)

__all__ = [
    "PROTOCOLS", "BacklightDriver", "DeviceEmulator", "DriverStats", "LedCountMismatch", "Protocol", "Reply",
    "ReplyParser", "Transport", "TransportLost", "TransportTimeout", "USBTransport", "VirtualTransport",
    "make_protocol", "open_driver", "open_transport", "power_cap",
]
