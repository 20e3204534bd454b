"""A fake Ocean Optics USB2000+ at the pyusb boundary (``usb.core.Device``), for pyseabreeze.

Only ``usb.core.find`` is replaced (``FakeUSBBus.install``); everything above it is the real
pyseabreeze 2.11.0 code, which talks the OOI protocol to this object as to the instrument:

- on ``Spectrometer`` open: ``set_configuration``, ``get_active_configuration`` (endpoint packet
  sizes), 0x01 initialise, 0x6B 0x04 FPGA firmware version (3-byte reply on 0x81; major >= 3
  would make pyseabreeze call the device a FLAMES), 0xFE status (16 bytes on 0x81; byte 14 =
  USB speed, 0x80 = high speed, so spectra come on 0x82), 0x05 EEPROM queries (17-byte replies
  on 0x81: 0x05, slot, 15 data bytes): slot 17 (saturation level, data bytes 4-5), slot 0
  (serial number), slot 14 and 6..13 (non-linearity order and coefficients), slots 1..4
  (wavelength calibration c0..c3, lambda(p) = sum c_i p^i [nm]);
- 0x02 + uint32 LE: integration time [us]; 0x09: request a spectrum, answered on 0x82 with
  2048 uint16 LE counts and the sync byte 0x69 (4097 bytes, read in one transfer);
- on close: ``reset()``.

Slot texts are ASCII, zero-terminated within the 15 data bytes (at most 14 characters).
pyseabreeze multiplies the counts by 65535 / saturation level when slot 17 holds a non-zero
level; the default level 0 leaves the counts exactly as the spectrum hook gave them.

Faults for tests: ``unplug`` (every later transfer raises USBError errno 19 and ``find`` no
longer lists it), ``fail_next`` (one transfer fails), ``hang_next_read`` / ``release`` (a read
blocks until released), ``saturate`` (pixels at the detector's full scale), ``pace`` (a spectrum
is ready only after the integration time). A read with nothing to answer raises
``USBTimeoutError`` at once (a real device would wait for the time-out first).
"""

from __future__ import annotations

import array
import collections
import errno
import itertools
import struct
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np
import usb.core

__all__ = [
    "EP_OUT",
    "EP_REPLY_IN",
    "EP_SPECTRUM_IN",
    "FakeUSB2000Plus",
    "FakeUSBBus",
    "PIXELS",
    "PRODUCT_ID",
    "SYNC_BYTE",
    "VENDOR_ID",
    "default_spectrum",
    "opcodes",
    "usb_error",
]

VENDOR_ID = 0x2457
PRODUCT_ID = 0x101E
EP_OUT = 0x01
"""Commands (pyseabreeze's ep_out)."""
EP_REPLY_IN = 0x81
"""Replies to queries (pyseabreeze's 'low_speed' endpoint)."""
EP_SPECTRUM_IN = 0x82
"""Spectra at USB 2.0 high speed (pyseabreeze's 'high_speed' endpoint)."""
EP_ALT_IN = 0x86
PIXELS = 2048
MAX_COUNTS = 65535
SYNC_BYTE = 0x69

OP_INIT = 0x01
OP_INTEGRATION_TIME = 0x02
OP_LAMP_ENABLE = 0x03
OP_QUERY_INFO = 0x05
OP_REQUEST_SPECTRUM = 0x09
OP_TRIGGER_MODE = 0x0A
OP_WRITE_REGISTER = 0x6A
OP_READ_REGISTER = 0x6B
OP_STATUS = 0xFE
REG_FIRMWARE_VERSION = 0x04

_LIBUSB_ERRORS = {  # errno -> (pyusb message, libusb error code), as usb.backend.libusb1 says
    errno.ENODEV: ("No such device (it may have been disconnected)", -4),
    errno.EBUSY: ("Resource busy", -6),
    errno.ETIMEDOUT: ("Operation timed out", -7),
    errno.EOVERFLOW: ("Overflow", -8),
    errno.EIO: ("Input/Output Error", -1),
}
_addresses = itertools.count(2)


def usb_error(err: int) -> usb.core.USBError:
    """The USBError pyusb's libusb1 backend raises for errno ``err`` (USBTimeoutError for 110)."""
    text, code = _LIBUSB_ERRORS.get(err, ("Other error", -99))
    cls = usb.core.USBTimeoutError if err == errno.ETIMEDOUT else usb.core.USBError
    return cls(text, code, err)


def default_spectrum(integration_us: int) -> np.ndarray:
    """Counts (2048,): a 1500-count dark level and one band growing with the integration time."""
    p = np.arange(PIXELS, dtype=np.float64)
    return 1500.0 + 0.05 * integration_us * np.exp(-(((p - 1024.0) / 30.0) ** 2))


def _slot_text(text: str) -> bytes:
    raw = text.encode("ascii")
    if len(raw) > 14:
        raise ValueError(f"EEPROM slot text {text!r}: more than 14 characters")
    return raw.ljust(15, b"\x00")


def _number_text(value: float) -> str:
    text = repr(float(value))
    return text if len(text) <= 14 else f"{value:.6e}"


class _Endpoint:
    def __init__(self, address: int, size: int) -> None:
        self.bEndpointAddress = address
        self.wMaxPacketSize = size


class _Interface:
    def __init__(self, endpoints: Sequence[_Endpoint]) -> None:
        self._endpoints = tuple(endpoints)

    def endpoints(self) -> tuple[_Endpoint, ...]:
        return self._endpoints


class _FakeBackend:
    """Stands for the pyusb backend object (pyseabreeze only asks for its module's name)."""


class FakeUSB2000Plus:
    """A USB2000+ as pyusb presents it (see the module docstring).

    serial : EEPROM slot 0. wavelength_coeffs : c0..c3 [nm, nm/px, ...] stored as text in slots
    1..4 (``wavelength_coeffs`` afterwards holds the values as stored). spectrum : hook
    integration time [us] -> counts (2048,), called for every 0x09 (rounded, clipped to
    0..65535). saturation_level : EEPROM slot 17 (0 = not programmed). fpga_version : (major,
    minor, patch) at FPGA register 0x04. pace : a spectrum becomes readable only after the
    integration time (reads wait for it up to their time-out).

    Records: ``transfers`` (endpoint, bytes) in order, OUT = commands sent, IN = replies read;
    ``commands`` (the OUT ones); ``unknown_commands``; ``resets``.
    """

    def __init__(self, serial: str = "USB2+F01234", *,
                 wavelength_coeffs: Sequence[float] = (780.0, 0.17, -1.2e-05, -2e-10),
                 nonlinearity_coeffs: Sequence[float] = (0.9, 1e-05, 0, 0, 0, 0, 0, 0),
                 saturation_level: int = 0, fpga_version: tuple[int, int, int] = (2, 1, 0),
                 spectrum: Callable[[int], Any] = default_spectrum, pace: bool = False,
                 default_integration_us: int = 100_000) -> None:  # fmt: skip
        if len(wavelength_coeffs) != 4 or len(nonlinearity_coeffs) != 8:
            raise ValueError("wavelength_coeffs: 4 values; nonlinearity_coeffs: 8 values")
        self.serial = serial
        self.idVendor = VENDOR_ID
        self.idProduct = PRODUCT_ID
        self.bus = 1
        self.address = next(_addresses)  # unique: pyseabreeze caches devices by bus/address
        self.backend = _FakeBackend()
        self.default_timeout = 1000
        self.spectrum = spectrum
        self.pace = pace
        self.saturation_level = int(saturation_level)
        self.fpga_version = fpga_version
        self.integration_us = int(default_integration_us)
        self.trigger_mode = 0
        self.lamp_enabled = False
        major, minor, patch = fpga_version
        self.registers: dict[int, int] = {REG_FIRMWARE_VERSION: major << 12 | minor << 4 | patch}
        self.eeprom: dict[int, bytes] = {0: _slot_text(serial), 14: _slot_text("7")}
        for i, c in enumerate(wavelength_coeffs):
            self.eeprom[1 + i] = _slot_text(_number_text(c))
        for i, c in enumerate(nonlinearity_coeffs):
            self.eeprom[6 + i] = _slot_text(_number_text(c))
        self.eeprom[17] = bytes(4) + struct.pack("<H", self.saturation_level) + bytes(9)
        self.wavelength_coeffs = tuple(float(self.eeprom[1 + i].rstrip(b"\x00")) for i in range(4))
        self._config = dict(wavelength_coeffs=wavelength_coeffs,
                            nonlinearity_coeffs=nonlinearity_coeffs,
                            saturation_level=saturation_level, fpga_version=fpga_version,
                            spectrum=spectrum, pace=pace,
                            default_integration_us=default_integration_us)  # fmt: skip
        self.transfers: list[tuple[int, bytes]] = []
        self.unknown_commands: list[bytes] = []
        self.resets = 0
        self.configured = False
        self.claimed_elsewhere = False
        """set_configuration fails with EBUSY (another process has the device)."""
        self.unplugged = False
        self._saturated: np.ndarray | None = None
        self._fail_next: int | None = None
        self._replies: dict[int, collections.deque[tuple[float, bytes]]] = {
            EP_REPLY_IN: collections.deque(), EP_SPECTRUM_IN: collections.deque(),
        }  # fmt: skip
        self._cond = threading.Condition()
        self._hang_endpoint: int | None = None
        self._hung = threading.Event()
        self._released = threading.Event()
        self._release_errno: int | None = None

    def __repr__(self) -> str:
        state = " unplugged" if self.unplugged else ""
        return f"<FakeUSB2000Plus {self.serial} bus {self.bus} address {self.address}{state}>"

    # ------------------------------------------------------------------ test controls
    @property
    def commands(self) -> list[bytes]:
        """Every command sent (bytes written to endpoint 0x01), in order."""
        return [data for ep, data in self.transfers if ep == EP_OUT]

    def wavelengths_nm(self) -> np.ndarray:
        """Per pixel wavelength [nm] from the stored calibration (for spectrum hooks)."""
        return np.polynomial.polynomial.polyval(np.arange(PIXELS, dtype=np.float64),
                                                self.wavelength_coeffs)  # fmt: skip

    def set_counts(self, counts: Any) -> None:
        """Return these counts (2048,) for every spectrum from now on."""
        fixed = np.asarray(counts, dtype=np.float64).copy()
        if fixed.shape != (PIXELS,):
            raise ValueError(f"counts: shape {fixed.shape}, expected ({PIXELS},)")
        self.spectrum = lambda _integration_us: fixed

    @property
    def full_scale_raw(self) -> int:
        """The raw count of a saturated pixel (the slot 17 level, 65535 when unprogrammed)."""
        return self.saturation_level or MAX_COUNTS

    def saturate(self, pixels: Any = slice(1000, 1010)) -> None:
        """From now on these pixels read at full scale (``clear_saturation`` ends it)."""
        mask = np.zeros(PIXELS, dtype=bool)
        mask[pixels] = True
        self._saturated = mask

    def clear_saturation(self) -> None:
        self._saturated = None

    def unplug(self) -> None:
        """The device is gone: every later transfer (and reset) raises USBError errno 19."""
        self.unplugged = True
        self.release(errno.ENODEV)

    def fail_next(self, err: int = errno.ENODEV) -> None:
        """The next transfer (read or write) raises USBError with this errno, once."""
        self._fail_next = err

    def hang_next_read(self, endpoint: int = EP_SPECTRUM_IN) -> None:
        """The next read on ``endpoint`` blocks (ignoring its time-out) until ``release``."""
        self._released.clear()
        self._hung.clear()
        self._release_errno = None
        self._hang_endpoint = endpoint

    def wait_hung(self, timeout_s: float) -> bool:
        """Whether a read is blocked in ``hang_next_read`` (waits up to ``timeout_s``)."""
        return self._hung.wait(timeout_s)

    def release(self, err: int | None = None) -> None:
        """Let a hung read go on (it returns its data), or fail it with errno ``err``."""
        self._release_errno = err
        self._released.set()

    def replacement(self) -> FakeUSB2000Plus:
        """The same instrument plugged in again (new address, fresh state)."""
        return FakeUSB2000Plus(self.serial, **self._config)

    # ------------------------------------------------------------------ pyusb Device
    def is_kernel_driver_active(self, interface: int) -> bool:
        return False

    def detach_kernel_driver(self, interface: int) -> None:
        pass

    def set_configuration(self, configuration: Any = None) -> None:
        self._check_present()
        if self.claimed_elsewhere:
            raise usb_error(errno.EBUSY)
        self.configured = True

    def get_active_configuration(self) -> list[_Interface]:
        self._check_present()
        sizes = ((EP_OUT, 512), (EP_REPLY_IN, 512), (EP_SPECTRUM_IN, 512), (EP_ALT_IN, 512))
        return [_Interface([_Endpoint(a, s) for a, s in sizes])]

    def reset(self) -> None:
        self._check_present()
        self.resets += 1
        self.configured = False
        with self._cond:
            for queue in self._replies.values():
                queue.clear()

    def write(self, endpoint: int, data: Any, timeout: int | None = None) -> int:
        self._check_transfer()
        if endpoint != EP_OUT:
            raise ValueError(f"fake USB2000+: write to endpoint 0x{endpoint:02X}")
        data = bytes(data)
        self.transfers.append((EP_OUT, data))
        self._command(data)
        return len(data)

    def read(self, endpoint: int, size_or_buffer: Any, timeout: int | None = None
             ) -> array.array:  # fmt: skip
        self._check_transfer()
        size = size_or_buffer if isinstance(size_or_buffer, int) else len(size_or_buffer)
        if self._hang_endpoint == endpoint:
            self._hang_endpoint = None
            self._hung.set()
            self._released.wait()
            if self._release_errno is not None:
                raise usb_error(self._release_errno)
            self._check_transfer()
        data = self._next_reply(endpoint, self.default_timeout if timeout is None else timeout)
        if len(data) > size:
            raise usb_error(errno.EOVERFLOW)
        self.transfers.append((endpoint, data))
        return array.array("B", data)

    # ------------------------------------------------------------------ protocol
    def _check_present(self) -> None:
        if self.unplugged:
            raise usb_error(errno.ENODEV)

    def _check_transfer(self) -> None:
        err, self._fail_next = self._fail_next, None
        if err is not None:
            raise usb_error(err)
        self._check_present()

    def _reply(self, endpoint: int, data: bytes, ready_at: float = 0.0) -> None:
        with self._cond:
            self._replies[endpoint].append((ready_at, data))
            self._cond.notify_all()

    def _next_reply(self, endpoint: int, timeout_ms: int) -> bytes:
        """The next reply on ``endpoint``; nothing queued: time-out at once; a paced spectrum
        not ready yet: wait for it up to the time-out."""
        queue = self._replies.get(endpoint)
        deadline = time.monotonic() + timeout_ms / 1000.0
        with self._cond:
            while True:
                if not queue:
                    raise usb_error(errno.ETIMEDOUT)
                now = time.monotonic()
                if queue[0][0] <= now:
                    return queue.popleft()[1]
                if now >= deadline:
                    raise usb_error(errno.ETIMEDOUT)
                self._cond.wait(min(queue[0][0], deadline) - now)

    def _command(self, data: bytes) -> None:
        op = data[0] if data else None
        handler = _HANDLERS.get(op) if op is not None else None
        if handler is None or len(data) != handler[0]:
            self.unknown_commands.append(data)
            return
        handler[1](self, data)

    def _op_init(self, data: bytes) -> None:
        pass  # 0x01: nothing observable to emulate

    def _op_integration_time(self, data: bytes) -> None:
        (self.integration_us,) = struct.unpack("<I", data[1:5])

    def _op_lamp_enable(self, data: bytes) -> None:
        self.lamp_enabled = bool(struct.unpack("<H", data[1:3])[0])

    def _op_trigger_mode(self, data: bytes) -> None:
        (self.trigger_mode,) = struct.unpack("<H", data[1:3])

    def _op_query_info(self, data: bytes) -> None:
        slot = data[1]
        self._reply(EP_REPLY_IN, bytes((OP_QUERY_INFO, slot)) + self.eeprom.get(slot, bytes(15)))

    def _op_write_register(self, data: bytes) -> None:
        reg, value = struct.unpack("<BH", data[1:4])
        self.registers[reg] = value

    def _op_read_register(self, data: bytes) -> None:
        reg = data[1]
        self._reply(EP_REPLY_IN, struct.pack("<BH", reg, self.registers.get(reg, 0)))

    def _op_status(self, data: bytes) -> None:
        status = struct.pack("<HLBBBBBBBBBB", PIXELS, self.integration_us, int(self.lamp_enabled),
                             self.trigger_mode, 0, 9, 0, 0, 0, 0, 0x80, 0)  # fmt: skip
        self._reply(EP_REPLY_IN, status)

    def _op_request_spectrum(self, data: bytes) -> None:
        counts = np.asarray(self.spectrum(self.integration_us), dtype=np.float64)
        if counts.shape != (PIXELS,):
            raise ValueError(f"spectrum hook: shape {counts.shape}, expected ({PIXELS},)")
        raw = np.clip(np.rint(counts), 0, self.full_scale_raw).astype("<u2")
        if self._saturated is not None:
            raw[self._saturated] = self.full_scale_raw
        ready_at = time.monotonic() + self.integration_us * 1e-6 if self.pace else 0.0
        self._reply(EP_SPECTRUM_IN, raw.tobytes() + bytes((SYNC_BYTE,)), ready_at)


_HANDLERS: dict[int, tuple[int, Callable[[FakeUSB2000Plus, bytes], None]]] = {
    OP_INIT: (1, FakeUSB2000Plus._op_init),
    OP_INTEGRATION_TIME: (5, FakeUSB2000Plus._op_integration_time),
    OP_LAMP_ENABLE: (3, FakeUSB2000Plus._op_lamp_enable),
    OP_QUERY_INFO: (2, FakeUSB2000Plus._op_query_info),
    OP_REQUEST_SPECTRUM: (1, FakeUSB2000Plus._op_request_spectrum),
    OP_TRIGGER_MODE: (3, FakeUSB2000Plus._op_trigger_mode),
    OP_WRITE_REGISTER: (4, FakeUSB2000Plus._op_write_register),
    OP_READ_REGISTER: (2, FakeUSB2000Plus._op_read_register),
    OP_STATUS: (1, FakeUSB2000Plus._op_status),
}
"""Opcode -> (command length [bytes], handler), as pyseabreeze's OOIProtocol packs them."""


class FakeUSBBus:
    """The devices plugged in; ``install`` makes ``usb.core.find`` search them (and only them)."""

    def __init__(self, *devices: FakeUSB2000Plus) -> None:
        self.devices: list[FakeUSB2000Plus] = list(devices)

    def install(self, monkeypatch: Any) -> FakeUSBBus:
        """Replace ``usb.core.find`` for the test (pytest's ``monkeypatch``)."""
        monkeypatch.setattr(usb.core, "find", self.find)
        return self

    def plug(self, device: FakeUSB2000Plus) -> FakeUSB2000Plus:
        self.devices.append(device)
        return device

    def unplug(self, device: FakeUSB2000Plus) -> None:
        device.unplug()
        self.devices.remove(device)

    def find(self, find_all: bool = False, backend: Any = None,
             custom_match: Callable[[Any], bool] | None = None, **args: Any) -> Any:  # fmt: skip
        """pyusb's ``find``: descriptor fields as keywords, ``custom_match``, ``find_all``."""
        found = [d for d in self._present()
                 if all(getattr(d, k, None) == v for k, v in args.items())
                 and (custom_match is None or custom_match(d))]  # fmt: skip
        if find_all:
            return iter(found)
        return found[0] if found else None

    def _present(self) -> Iterator[FakeUSB2000Plus]:
        return (d for d in self.devices if not d.unplugged)


def opcodes(commands: Iterable[bytes]) -> list[int]:
    """The first byte of each command."""
    return [c[0] for c in commands if c]
