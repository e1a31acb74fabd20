"""A printer's serial port, opened by one owner: pyserial's exclusive open plus a lock file per port.

A second opener (another program, or another link in this process) is refused with a message
naming the holder; a device path that does not exist is answered with the stable
/dev/serial/by-id/ names there are.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import re
import tempfile
from pathlib import Path

import serial

from gatekeeper.printer.link_errors import PrinterPortBusy, PrinterUnavailable

__all__ = ["PortLock", "open_serial", "by_id_hint"]


def _lock_dir() -> Path:
    configured = os.environ.get("GATEKEEPER_LOCK_DIR")
    if configured:
        return Path(configured)
    return Path(tempfile.gettempdir()) / "gatekeeper-locks"


# URL schemes whose "device" lives inside this process: the same name in another process is
# another printer, so their lock is per process.
_IN_PROCESS_SCHEMES = ("sim", "loop", "spy")


def _lock_key(port: str) -> str:
    """One key per printer: a device's real path, a URL without its ?options (+ the pid for sim://)."""
    if "://" in port:
        key = port.split("?", 1)[0].rstrip("/")
        if key.split("://", 1)[0].lower() in _IN_PROCESS_SCHEMES:
            key += f"@pid{os.getpid()}"
        return key
    return os.path.realpath(port)


class PortLock:
    """An exclusive, non-blocking flock on a per-port file, held for the link's whole life.

    The file is removed on release. That is safe because a locker checks, after taking the
    flock, that the path still names the inode it locked (else it locked a removed file and
    tries again), so two holders can never each hold "the" lock.
    """

    def __init__(self, port: str):
        key = _lock_key(port)
        directory = _lock_dir()
        directory.mkdir(parents=True, exist_ok=True)
        safe = re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_")[-40:]
        self.path = directory / f"{safe}-{hashlib.sha1(key.encode()).hexdigest()[:10]}.lock"
        for _attempt in range(5):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o664)
            try:
                # flock conflicts between open file descriptions, even within one process.
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = ""
                try:
                    holder = os.pread(fd, 200, 0).decode("ascii", "replace").strip()
                except OSError:
                    pass
                os.close(fd)
                raise PrinterPortBusy(
                    f"already in use ({holder or 'by another program'}; lock {self.path}); two programs must never "
                    "share a printer: stop the other one (is the gatekeeper daemon running?) and retry", port) from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the holder released and removed it meanwhile: lock the new file
        else:
            raise PrinterPortBusy(f"the lock file {self.path} keeps changing; another program is opening it", port)
        self._fd = fd
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} holds {key}\n".encode(), 0)

    def release(self) -> None:
        if self._fd >= 0:
            try:
                try:
                    os.unlink(self.path)  # still locked: nobody can have taken this inode meanwhile
                except OSError:
                    pass
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = -1


def by_id_hint() -> str:
    by_id = Path("/dev/serial/by-id")
    names = sorted(str(p) for p in by_id.glob("*")) if by_id.is_dir() else []
    if names:
        return "stable names in /dev/serial/by-id/: " + ", ".join(names[:6])
    return "no /dev/serial/by-id/ names exist (is the printer plugged in and powered?)"


def open_serial(port: str, baud: int) -> serial.SerialBase:
    is_url = "://" in port
    try:
        if is_url:  # exclusive where the handler supports it (sim:// does); the lock file covers the rest
            return serial.serial_for_url(port, baudrate=baud, timeout=0.05, write_timeout=5.0, exclusive=True)
        return serial.Serial(port, baudrate=baud, timeout=0.05, write_timeout=5.0, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        text = str(exc)
        lowered = text.lower()
        if "exclusively lock" in lowered or "resource temporarily unavailable" in lowered:
            raise PrinterPortBusy("already in use by another program (the device is locked); two programs must "
                                  "never share a printer", port) from None
        if not is_url and ("no such file" in lowered or "errno 2" in lowered):
            raise PrinterUnavailable(f"no such serial device; prefer a /dev/serial/by-id/ name, ttyUSB numbers "
                                     f"change between boots; {by_id_hint()}", port) from None
        if "permission denied" in lowered or "errno 13" in lowered:
            raise PrinterUnavailable("permission denied: add the user to the dialout group", port) from None
        raise PrinterUnavailable(f"cannot open the port: {text}", port) from None
