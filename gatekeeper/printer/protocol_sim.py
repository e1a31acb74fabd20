"""pyserial URL handler for ``sim://NAME?option=value&...``: the in-process virtual printer NAME.

Options (all optional; on the first open of NAME they build its printer, a later open with
different options replaces it, the same or none keep it):

identity   marlin | ender3-v2 | prusa | mk3s | mk4 | klipper | marlin-3d-printer (default marlin)
faults     a fault plan, e.g. corrupt:0.02,drop_ok:0.01,reset_at:500 (gatekeeper.printer.sim.faults)
seed       seed of the fault draws                   (default 0)
baud       throttle the line to this many bits/s, 10 bits a byte (default: not throttled)
sd         folder behind the SD card                 (default: a private temporary folder)
clock      simulated seconds per real second         (default 100)
resend_ok  1 = send ok after each Resend, as Marlin 2.x does (default 0)
line_ms    processing time per received line, ms    (default 0)
boot_ms    bytes received this long after a reset are lost (default 0)
advanced_ok 1 = Marlin's ADVANCED_OK answers: ok N<line> P<planner> B<buffer> (default 0)
reset_on_open 0 = an open keeps the board's state, SD print included, and prints no banner
           (native-USB boards, reset-on-DTR disabled); 1 = every open reboots it (default:
           1 for marlin and prusa, 0 for klipper)

Every open is a board reset with a fresh banner, unless reset_on_open is 0 (Klipper's default).
`exclusive=True` refuses a second open while one is open, as flock on a tty does.
"""

from __future__ import annotations

import time
import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, to_bytes

from gatekeeper.errors import GatekeeperError
from gatekeeper.printer import simulator
from gatekeeper.printer.sim.wire import LinkClosed

__all__ = ["Serial", "parse_sim_url"]

_OPTIONS = {
    "identity": ("identity", str),
    "faults": ("faults", str),
    "seed": ("seed", int),
    "baud": ("baud", int),
    "sd": ("sd_dir", str),
    "clock": ("clock_speed", float),
    "resend_ok": ("ok_after_resend", lambda v: v.lower() in ("1", "true", "yes", "on")),
    "line_ms": ("line_time_s", lambda v: float(v) / 1000.0),
    "boot_ms": ("boot_time_s", lambda v: float(v) / 1000.0),
    "advanced_ok": ("advanced_ok", lambda v: v.lower() in ("1", "true", "yes", "on")),
    "reset_on_open": ("reset_on_open", lambda v: _flag(v)),
}


def _flag(value: str) -> bool:
    """A strict on/off option: a typo is an error, not a silent "off"."""
    word = value.strip().lower()
    if word in ("1", "true", "yes", "on"):
        return True
    if word in ("0", "false", "no", "off"):
        return False
    raise ValueError(value)


def parse_sim_url(url: str) -> tuple[str, dict]:
    """(NAME, VirtualPrinter keyword arguments) of a ``sim://`` URL; SerialException when malformed."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != "sim":
        raise SerialException(f"{url}: expected a URL of the form sim://NAME?identity=marlin&faults=...")
    name = parts.netloc or parts.path.strip("/") or "default"
    config: dict = {}
    for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        if key not in _OPTIONS:
            raise SerialException(f"{url}: unknown option {key!r} (known: {', '.join(_OPTIONS)})")
        target, convert = _OPTIONS[key]
        try:
            config[target] = convert(values[-1])
        except ValueError:
            raise SerialException(f"{url}: option {key}={values[-1]!r} is not valid") from None
    return name, config


class Serial(SerialBase):
    """A pyserial port whose other end is a VirtualPrinter."""

    def open(self) -> None:
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        name, config = parse_sim_url(self._port)
        try:
            self._printer = simulator.open_printer(name, **config)
        except (GatekeeperError, ValueError) as exc:
            raise SerialException(f"{self._port}: {exc}") from None
        try:
            self._conn = self._printer.connect(exclusive=bool(self._exclusive))
        except BlockingIOError:
            raise SerialException(
                f"Could not exclusively lock port {self._port}: [Errno 11] Resource temporarily unavailable"
            ) from None
        self.is_open = True

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            self._printer.disconnect(self._conn)

    def _reconfigure_port(self, *args, **kwargs) -> None:
        """Nothing to configure: the line speed is the URL's baud option."""

    def _update_dtr_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass

    def _check(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        if self._conn.lost:
            raise SerialException("device reports readiness to read but returned no data "
                                  "(device disconnected or multiple access on port?)")

    @property
    def in_waiting(self) -> int:
        self._check()
        return self._conn.tx.available()

    def read(self, size: int = 1) -> bytes:
        """Up to `size` bytes, waiting at most `timeout` seconds (None: until `size` arrived)."""
        self._check()
        deadline = None if self._timeout is None else time.monotonic() + self._timeout
        data = bytearray()
        try:
            while len(data) < size:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                chunk = self._conn.tx.read(size - len(data), left)
                data += chunk
                if not chunk and (deadline is None or time.monotonic() >= deadline):
                    break
        except LinkClosed:
            if not data:
                self._check()
                raise SerialException("device disconnected") from None
        return bytes(data)

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        if len(expected) != 1 or size is not None:
            return super().read_until(expected, size)
        self._check()
        try:
            return self._conn.tx.read_until(expected, self._timeout, partial=True) or b""
        except LinkClosed:
            self._check()
            raise SerialException("device disconnected") from None

    def readline(self, size: int = -1) -> bytes:
        return self.read_until(b"\n", None if size is None or size < 0 else size)

    def write(self, data) -> int:
        self._check()
        data = to_bytes(data)
        try:
            self._conn.rx.write(data)
        except LinkClosed:
            raise SerialException("write failed: [Errno 5] Input/output error") from None
        return len(data)

    def flush(self) -> None:
        self._check()

    def reset_input_buffer(self) -> None:
        self._check()
        self._conn.tx.discard_arrived()

    def reset_output_buffer(self) -> None:
        self._check()

    @property
    def out_waiting(self) -> int:
        return 0

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
