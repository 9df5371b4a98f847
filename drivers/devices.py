"""What a prototype can be connected to: monitors and their modes, serial ports, USB devices."""

from __future__ import annotations

import glfw
from hwdisplay.drivers.gl import init_glfw, require_display

from hwdisplay.errors import DeviceError


def monitors() -> list[dict[str, object]]:
    """The connected monitors: index, name, position, physical size, current mode and every mode.

    Raises
    ------
    DeviceError
        If no display is reachable.
    """
    require_display()
    init_glfw(glfw.ANY_PLATFORM)
    try:
        out = []
        for i, m in enumerate(glfw.get_monitors() or []):
            mode = glfw.get_video_mode(m)
            out.append({
                "index": i,
                "name": glfw.get_monitor_name(m).decode(errors="replace"),
                "position": tuple(glfw.get_monitor_pos(m)),
                "physical_mm": tuple(glfw.get_monitor_physical_size(m)),
                "mode": (mode.size.width, mode.size.height, mode.refresh_rate),
                "modes": sorted({(v.size.width, v.size.height, v.refresh_rate) for v in glfw.get_video_modes(m)},
                                reverse=True),
            })
        return out
    finally:
        glfw.terminate()


def serial_ports() -> list[dict[str, str]]:
    """Serial ports a backlight controller could be on (pyserial's port list)."""
    from serial.tools import list_ports

    return [{"device": p.device, "description": p.description or "", "hwid": p.hwid or ""}
            for p in sorted(list_ports.comports(), key=lambda p: p.device)]


def usb_devices() -> list[dict[str, str]]:
    """USB devices (VID:PID and names) through pyusb.

    Raises
    ------
    DeviceError
        If pyusb has no backend (libusb missing).
    """
    import usb.core
    import usb.util

    try:
        found = list(usb.core.find(find_all=True))
    except usb.core.NoBackendError:
        raise DeviceError("no USB backend (apt-get install libusb-1.0-0)") from None
    out = []
    for d in found:
        try:
            product = usb.util.get_string(d, d.iProduct) if d.iProduct else ""
        except (usb.core.USBError, ValueError, NotImplementedError):
            product = ""  # reading strings needs permission on most systems
        out.append({"id": f"{d.idVendor:04x}:{d.idProduct:04x}", "bus": f"{d.bus}:{d.address}",
                    "product": product or ""})
    return out


def report() -> str:
    """Everything above as text for ``hwdisplay monitors``; what is unavailable says why."""
    lines = ["monitors:"]
    try:
        found = monitors()
        if not found:
            lines.append("  none connected")
        for m in found:
            w, h, hz = m["mode"]
            lines.append(f"  {m['index']}: {m['name']!r} at {m['position'][0]},{m['position'][1]}, "
                         f"{m['physical_mm'][0]}x{m['physical_mm'][1]} mm, now {w}x{h}@{hz}Hz")
            lines.append("     modes: " + ", ".join(f"{a}x{b}@{r}" for a, b, r in m["modes"]))
    except DeviceError as error:
        lines.append(f"  unavailable: {error}")
    lines.append("serial ports:")
    ports = serial_ports()
    lines += [f"  {p['device']}: {p['description']} [{p['hwid']}]" for p in ports] or ["  none"]
    lines.append("USB devices:")
    try:
        devices = usb_devices()
        lines += [f"  {d['id']} bus {d['bus']} {d['product']}" for d in devices] or ["  none"]
    except DeviceError as error:
        lines.append(f"  unavailable: {error}")
    return "\n".join(lines)
