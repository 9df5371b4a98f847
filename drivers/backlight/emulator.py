"""A native-protocol LED backlight on a pseudo-terminal, running the reference firmware's C core.

`DeviceEmulator` builds `drivers/firmware/hdrled_core.c` with gcc into a shared library (cached under
`$XDG_CACHE_HOME/hwdisplay`, keyed by a hash of the source), loads it with ctypes and serves it on a real pty:
the host opens `emulator.path` (a symlink to the pty's slave) with pyserial as it would a USB-serial
controller. A background thread feeds the received bytes to the core with a monotonic millisecond clock,
writes its ACK/INFO replies back, runs its timers, and records every frame the device shows.

Faults, seeded: dropping or bit-flipping received bytes, delaying them, dropping whole replies, and
`unplug()` / `replug()` (a yanked cable, then a power-cycled device at the same path).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import os
import select
import shutil
import subprocess
import tempfile
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hwdisplay.drivers.backlight.protocol import HEADER_SIZE, KEEPALIVE_MS, MAX_LEDS

from hwdisplay.errors import DeviceError

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
CORE_SOURCES = ("hdrled_core.c", "hdrled_core.h")
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-O2", "-shared", "-fPIC")

# the counters, in the order of hdrled_core.h's HDRLED_CNT_* enum
COUNTERS = ("packets_ok", "frames_shown", "bad_crc", "bad_length", "bad_type", "led_count", "stale",
            "abandoned", "timeout_blanks", "skipped", "replies_lost")
EVENTS = ("frame", "blank", "timeout")  # HDRLED_EVENT_*

_SHOW_FN = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint16), ctypes.c_uint16,
                            ctypes.c_uint16, ctypes.c_int)
_CHUNK = 4096
_REPLY_CAP = 64 * 1024
_POLL_S = 0.005


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hwdisplay"


def build_core(directory: Path | None = None) -> Path:
    """The firmware core as a shared library, built with gcc unless a build of the same source is cached.

    Raises DeviceError if gcc is missing or the build fails.
    """
    digest = hashlib.sha256(" ".join(CFLAGS).encode())
    for name in CORE_SOURCES:
        digest.update(name.encode() + b"\0" + (FIRMWARE_DIR / name).read_bytes())
    directory = Path(directory) if directory is not None else cache_dir()
    lib = directory / f"libhdrled-{digest.hexdigest()[:16]}.so"
    if lib.exists():
        return lib
    gcc = shutil.which("gcc")
    if gcc is None:
        raise DeviceError("the backlight emulator needs gcc to build drivers/firmware/hdrled_core.c, "
                          "and gcc is not on PATH (install gcc)")
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=lib.stem + ".", suffix=".tmp", dir=directory)
    os.close(fd)
    try:
        result = subprocess.run([gcc, *CFLAGS, str(FIRMWARE_DIR / "hdrled_core.c"), "-o", tmp],
                                capture_output=True, text=True)
        if result.returncode != 0:
            raise DeviceError(f"gcc failed to build {FIRMWARE_DIR / 'hdrled_core.c'}: {result.stderr.strip()}")
        os.replace(tmp, lib)  # atomic: a concurrent build of the same source writes the same file
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    return lib


_LIB: ctypes.CDLL | None = None
_LIB_LOCK = threading.Lock()


def load_core() -> ctypes.CDLL:
    """The firmware core library (built if needed), with its function signatures declared."""
    global _LIB
    with _LIB_LOCK:
        if _LIB is None:
            lib = ctypes.CDLL(str(build_core()))
            p, u8p, u16, u32 = ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint8), ctypes.c_uint16, ctypes.c_uint32
            sigs = {
                "hdrled_core_size": ([], ctypes.c_size_t),
                "hdrled_init": ([p, u16, u16], ctypes.c_int),
                "hdrled_set_callback": ([p, _SHOW_FN, p], None),
                "hdrled_feed": ([p, u8p, ctypes.c_size_t, u32, u8p, ctypes.c_size_t], ctypes.c_size_t),
                "hdrled_tick": ([p, u32], ctypes.c_int),
                "hdrled_crc16": ([u8p, ctypes.c_size_t], u16),
                "hdrled_led_count": ([p], u16),
                "hdrled_shown": ([p], ctypes.POINTER(u16)),
                "hdrled_is_blank": ([p], ctypes.c_int),
                "hdrled_has_pending": ([p], ctypes.c_int),
                "hdrled_counter": ([p, ctypes.c_int], u32),
            }
            for name, (args, res) in sigs.items():
                fn = getattr(lib, name)
                fn.argtypes, fn.restype = args, res
            _LIB = lib
        return _LIB


class Core:
    """One instance of the C core (the firmware's state), driven directly through ctypes."""

    def __init__(self, led_count: int, keepalive_ms: int = KEEPALIVE_MS, on_show=None):
        """on_show(levels: np.ndarray copy, seq: int, event: str) is called whenever the shown levels change."""
        self.lib = load_core()
        self._mem = ctypes.create_string_buffer(self.lib.hdrled_core_size())
        self._ptr = ctypes.cast(self._mem, ctypes.c_void_p)
        self._reply = (ctypes.c_uint8 * _REPLY_CAP)()
        self._on_show = on_show
        self._callback = _SHOW_FN(self._show)  # kept referenced for as long as the core lives
        self.init(led_count, keepalive_ms)

    def init(self, led_count: int, keepalive_ms: int = KEEPALIVE_MS) -> None:
        """Power-up state: blank, nothing buffered, no last seq, counters zero."""
        if not 1 <= led_count <= MAX_LEDS or not 0 <= keepalive_ms <= 0xFFFF:
            raise ValueError(f"led_count {led_count} (1 … {MAX_LEDS}), keepalive_ms {keepalive_ms} (0 … 65535)")
        if self.lib.hdrled_init(self._ptr, led_count, keepalive_ms) != 0:
            raise ValueError(f"hdrled_init refused led_count {led_count}")
        self.lib.hdrled_set_callback(self._ptr, self._callback, None)

    def _show(self, _ctx, levels, count, seq, event):
        if self._on_show is not None:
            self._on_show(np.ctypeslib.as_array(levels, (count,)).copy(), int(seq), EVENTS[event])

    def feed(self, data: bytes, now_ms: int) -> bytes:
        """Feed received bytes; returns the reply bytes."""
        buf = (ctypes.c_uint8 * len(data)).from_buffer_copy(data) if data else None
        n = self.lib.hdrled_feed(self._ptr, buf, len(data), now_ms & 0xFFFFFFFF, self._reply, _REPLY_CAP)
        return bytes(self._reply[:n])

    def tick(self, now_ms: int) -> bool:
        return bool(self.lib.hdrled_tick(self._ptr, now_ms & 0xFFFFFFFF))

    @property
    def led_count(self) -> int:
        return self.lib.hdrled_led_count(self._ptr)

    @property
    def shown(self) -> np.ndarray:
        return np.ctypeslib.as_array(self.lib.hdrled_shown(self._ptr), (self.led_count,)).copy()

    @property
    def blank(self) -> bool:
        return bool(self.lib.hdrled_is_blank(self._ptr))

    @property
    def has_pending(self) -> bool:
        return bool(self.lib.hdrled_has_pending(self._ptr))

    def counters(self) -> dict[str, int]:
        return {name: self.lib.hdrled_counter(self._ptr, i) for i, name in enumerate(COUNTERS)}


@dataclass
class Faults:
    """Fault injection, changeable while the emulator runs: probabilities per received byte (drop, corrupt: one
    random bit flipped), per reply packet (drop_reply), and a delay before received bytes reach the core."""

    drop: float = 0.0
    corrupt: float = 0.0
    delay_s: float = 0.0
    drop_reply: float = 0.0


@dataclass(frozen=True)
class ShownFrame:
    time: float  # time.monotonic() when the device showed it
    seq: int  # the FRAME's seq
    levels: np.ndarray


@dataclass(frozen=True)
class BlankEvent:
    time: float
    reason: str  # "blank" (a BLANK packet) or "timeout" (keep-alive)


class DeviceEmulator:
    """A native-protocol backlight with `led_count` LEDs at `path`, a symlink to the current pty slave.

    `frames` lists every frame shown (ShownFrame), `blanks` every blanking (BlankEvent); `levels` and `blanked`
    are the LEDs now. Use as a context manager, or `start()` / `close()`.
    """

    def __init__(self, led_count: int, keepalive_ms: int = KEEPALIVE_MS, directory: str | os.PathLike | None = None,
                 seed: int = 0, *, name: str = "ttyHDR0", drop: float = 0.0, corrupt: float = 0.0,
                 delay_s: float = 0.0, drop_reply: float = 0.0):
        self.led_count = int(led_count)
        self.keepalive_ms = int(keepalive_ms)
        self.faults = Faults(drop, corrupt, delay_s, drop_reply)
        self.rng = np.random.default_rng(seed)
        self._own_dir = directory is None
        self.directory = Path(tempfile.mkdtemp(prefix="hwdisplay-led-")) if directory is None else Path(directory)
        self.path = str(self.directory / name)
        self.frames: list[ShownFrame] = []
        self.blanks: list[BlankEvent] = []
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._t0 = time.monotonic()
        self._core = Core(self.led_count, self.keepalive_ms, self._record)
        self._levels = np.zeros(self.led_count, dtype=np.uint16)
        self._blanked = True
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._started = False
        self._closed = False
        self.bytes_received = 0  # bytes read from the pty (before faults); counted once the core has them
        self.last_byte_at: float | None = None  # time.monotonic() when the last of them was read

    # --- lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> DeviceEmulator:
        if self._closed:
            raise DeviceError("the backlight emulator is closed")
        if not self._started:
            self._started = True
            self._plug()
        return self

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._unplug()
        if self._own_dir:
            shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self) -> DeviceEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def unplug(self) -> None:
        """Yank the cable: the pty closes and the symlink goes; the host's reads and writes fail."""
        self._unplug()

    def replug(self) -> None:
        """Plug a power-cycled device back in: a new pty at the same path, the core reset (LEDs blank)."""
        if self._closed:
            raise DeviceError("the backlight emulator is closed")
        self._unplug()
        with self._lock:
            self._core.init(self.led_count, self.keepalive_ms)
            self._levels = np.zeros(self.led_count, dtype=np.uint16)
            self._blanked = True
            self._changed.notify_all()
        self._started = True
        self._plug()

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = f"{self.path}.{os.getpid()}.tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)
        self._master, self._slave = master, slave
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(master, self._stop), name="hdrled-emulator",
                                        daemon=True)
        self._thread.start()

    def _unplug(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    # --- the device ------------------------------------------------------------------------------------------
    def now_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000)

    def _record(self, levels: np.ndarray, seq: int, event: str) -> None:
        # called by the core, from the emulator thread, with self._lock held
        now = time.monotonic()
        self._levels = levels
        self._blanked = event != "frame"
        if event == "frame":
            self.frames.append(ShownFrame(now, seq, levels))
        else:
            self.blanks.append(BlankEvent(now, event))
        self._changed.notify_all()

    def _faulty(self, data: bytes) -> bytes:
        f = self.faults
        if not (f.drop or f.corrupt):
            return data
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if f.corrupt:
            hit = self.rng.random(arr.size) < f.corrupt
            arr[hit] ^= (np.uint8(1) << self.rng.integers(0, 8, int(hit.sum()), dtype=np.uint8)).astype(np.uint8)
        if f.drop:
            arr = arr[self.rng.random(arr.size) >= f.drop]
        return arr.tobytes()

    def _drop_replies(self, replies: bytes) -> bytes:
        p = self.faults.drop_reply
        if not p or not replies:
            return replies
        out, i = bytearray(), 0
        while i < len(replies):  # the core writes whole packets back to back
            size = HEADER_SIZE + int.from_bytes(replies[i + 5:i + 7], "little") + 2
            if self.rng.random() >= p:
                out += replies[i:i + size]
            i += size
        return bytes(out)

    def _run(self, master: int, stop: threading.Event) -> None:
        pending: deque[tuple[float, bytes]] = deque()  # delayed input: (when to feed, bytes)
        out = bytearray()
        while not stop.is_set():
            timeout = _POLL_S
            if pending:
                timeout = min(timeout, max(0.0, pending[0][0] - time.monotonic()))
            try:
                readable, _, _ = select.select([master], [master] if out else [], [], timeout)
            except (OSError, ValueError):
                return
            data = raw = b""
            if readable:
                try:
                    data = raw = os.read(master, _CHUNK)
                    read_at = time.monotonic()
                except BlockingIOError:
                    pass
                except OSError as e:
                    if e.errno != errno.EIO:  # EIO: no slave open at this instant
                        return
                    time.sleep(_POLL_S)
            if data:
                data = self._faulty(data)
                if self.faults.delay_s > 0 or pending:
                    pending.append((time.monotonic() + self.faults.delay_s, data))
                    data = b""
            now = time.monotonic()
            while pending and pending[0][0] <= now:
                data += pending.popleft()[1]
            with self._lock:
                self.bytes_received += len(raw)
                if raw:
                    self.last_byte_at = read_at
                if data:
                    out += self._drop_replies(self._core.feed(data, self.now_ms()))
                self._core.tick(self.now_ms())
            if out:
                try:
                    n = os.write(master, out)
                    del out[:n]
                except BlockingIOError:
                    pass
                except OSError:
                    return
            if len(out) > _REPLY_CAP:  # nobody reads: a real device's TX buffer overflows too
                del out[:-_REPLY_CAP]

    # --- what the LEDs show ----------------------------------------------------------------------------------
    @property
    def levels(self) -> np.ndarray:
        """The levels the LEDs show now (a copy)."""
        with self._lock:
            return self._levels.copy()

    @property
    def blanked(self) -> bool:
        """True while the LEDs are blank: at power-up, after BLANK or after a keep-alive timeout."""
        with self._lock:
            return self._blanked

    @property
    def pending(self) -> bool:
        """A frame is buffered, waiting for LATCH."""
        with self._lock:
            return self._core.has_pending

    def counters(self) -> dict[str, int]:
        """The core's counters: packets_ok, frames_shown, bad_crc, bad_length, bad_type, led_count, stale, ..."""
        with self._lock:
            return self._core.counters()

    def wait_for(self, predicate, timeout: float = 5.0) -> bool:
        """Wait until predicate() is true (checked whenever the LEDs change, and every 10 ms); False on timeout."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._changed.wait(min(left, 0.01))
        return True

    def wait_frames(self, n: int, timeout: float = 5.0) -> bool:
        """Wait until at least n frames have been shown in all."""
        return self.wait_for(lambda: len(self.frames) >= n, timeout)

    def __repr__(self) -> str:
        state = "closed" if self._closed else "plugged" if self.plugged else "unplugged"
        return f"DeviceEmulator({self.led_count} LEDs at {self.path}, {state})"
