"""An SD card backed by a folder: M20 M21 M22 M23 M24 M25 M26 M27 M28 M29 M30 M524, printing from it."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING

from gatekeeper.printer import protocol as p
from gatekeeper.printer.protocol import strip_comment
from gatekeeper.printer.sim.params import Params

if TYPE_CHECKING:
    from gatekeeper.printer.simulator import VirtualPrinter

__all__ = ["SdCard"]

# Real time between two SD lines when nothing else paces the print (so M27 sees it running).
SD_LINE_S = 0.0005


class SdCard:
    """The card part. Files live in `folder` (a private temporary folder when None).

    Names are matched case-insensitively, as on FAT; a name with a path separator or ``..``
    does not open (a firmware sees one flat folder here).
    """

    def __init__(self, printer: "VirtualPrinter", folder: str | Path | None):
        self.printer = printer
        self._tmp = None
        if folder is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="gatekeeper-sd-")
            folder = self._tmp.name
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.executed: list[str] = []  # every command printed from the card, in order
        self.reset()
        for code in ("M20", "M21", "M22", "M23", "M24", "M25", "M26", "M27", "M28", "M29", "M30", "M524"):
            printer.register(code, getattr(self, f"cmd_{code}"))

    def reset(self) -> None:
        self.mounted = self.folder.is_dir()
        self.selected: Path | None = None
        self.size = 0
        self.position = 0
        self.printing = False
        self._reader: IO[bytes] | None = None
        if getattr(self, "_writer", None) is not None:
            self._writer.close()
        self._writer: IO[bytes] | None = None
        self.saving_name: str | None = None

    def close(self) -> None:
        """Close open files; remove the card's folder when it was a private temporary one."""
        self._close_reader()
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    @property
    def saving(self) -> bool:
        return self._writer is not None

    def _resolve(self, name: str) -> Path | None:
        name = name.strip().lstrip("/")
        if not name or "/" in name or "\\" in name or name in (".", ".."):
            return None
        for entry in self.folder.iterdir():
            if entry.name.lower() == name.lower():
                return entry
        return self.folder / name

    # -- handlers ---------------------------------------------------------------------------
    def cmd_M20(self, params: Params) -> None:
        send = self.printer.send
        send(p.SD_BEGIN_FILE_LIST)
        for entry in sorted(self.folder.iterdir()):
            if entry.is_file():
                send(f"{entry.name} {entry.stat().st_size}")
        send(p.SD_END_FILE_LIST)

    @property
    def _klipper(self) -> bool:
        return self.printer.identity.style == "klipper"

    def _announce_open(self, name: str) -> None:
        """Marlin 2's announceOpen() (cardreader.cpp): M23 and M28 first say which file they open."""
        if self.printer.identity.family == "marlin":
            self.printer.send(p.SD_NOW_FRESH_FILE.format(name=name))

    def cmd_M21(self, params: Params) -> None:
        self.mounted = self.folder.is_dir()
        if self._klipper:  # virtual_sdcard.py cmd_M21: a bare "SD card ok"
            self.printer.send(p.KLIPPER_SD_CARD_OK)
            return
        self.printer.send(p.SD_CARD_OK if self.mounted else p.SD_INIT_FAIL)

    def cmd_M22(self, params: Params) -> None:
        self.reset()
        self.mounted = False
        self.printer.send(p.SD_CARD_RELEASED)

    def cmd_M23(self, params: Params) -> None:
        # The firmware names the file as the host spelt it (Marlin: the path's last segment,
        # Klipper: the word after M23), not as the card stores it.
        name = params.text.strip()
        self._announce_open(name)
        path = self._resolve(params.text)
        if path is None or not path.is_file():
            if self._klipper:
                self.printer.error("Unable to open file")  # virtual_sdcard.py cmd_M23
            else:
                self.printer.send(p.SD_OPEN_FAILED.format(name=name))
            return
        self._close_reader()
        self.selected, self.size, self.position = path, path.stat().st_size, 0
        opened = p.KLIPPER_FILE_OPENED if self._klipper else p.SD_FILE_OPENED
        self.printer.send(opened.format(name=name, size=self.size))
        self.printer.send(p.SD_FILE_SELECTED)

    def cmd_M24(self, params: Params) -> None:
        if self.selected is None:
            return
        if self._reader is None:
            self._reader = open(self.selected, "rb")
            self._reader.seek(self.position)
        self.printing = True

    def cmd_M25(self, params: Params) -> None:
        self.printing = False

    def cmd_M26(self, params: Params) -> None:
        if self.selected is not None and params.has("S"):
            self.position = max(0, min(self.size, params.int("S", 0)))
            if self._reader is not None:
                self._reader.seek(self.position)

    def cmd_M27(self, params: Params) -> None:
        # Klipper (virtual_sdcard.py cmd_M27) reports a selected file's position, printing or not.
        # Prusa MK3S (Firmware/cardreader.cpp getStatus): "SD print paused" while paused, else the
        # file's name, the bytes and the time printed (hh:mm) on three lines.
        if self.printer.identity.family == "prusa" and self._reader is not None:
            if not self.printing:
                self.printer.send("SD print paused")
                return
            assert self.selected is not None
            self.printer.send(self.selected.name)
            self.printer.send(p.SD_PRINTING_BYTE.format(done=self.position, total=self.size))
            self.printer.send("00:00")
            return
        if self._reader is not None or (self._klipper and self.selected is not None):
            self.printer.send(p.SD_PRINTING_BYTE.format(done=self.position, total=self.size))
        else:
            self.printer.send(p.KLIPPER_NOT_SD_PRINTING if self._klipper else p.SD_NOT_PRINTING)

    def cmd_M28(self, params: Params) -> None:
        if self._klipper:  # virtual_sdcard.py registers M28, M29 and M30 as cmd_error
            self.printer.error(p.KLIPPER_SD_WRITE_UNSUPPORTED)
            return
        name = params.text.strip()
        self._announce_open(name)
        path = self._resolve(params.text)
        if path is None:
            self.printer.send(p.SD_OPEN_FAILED.format(name=name))
            return
        self._writer = open(path, "wb")
        self.saving_name = path.name
        self.printer.send(p.SD_WRITING_TO_FILE.format(name=name))

    def cmd_M29(self, params: Params) -> None:
        if self._klipper:
            self.printer.error(p.KLIPPER_SD_WRITE_UNSUPPORTED)
            return
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            self.printer.send(p.SD_DONE_SAVING)

    def cmd_M30(self, params: Params) -> None:
        if self._klipper:
            self.printer.error(p.KLIPPER_SD_WRITE_UNSUPPORTED)
            return
        path = self._resolve(params.text)
        if path is not None and path.is_file() and path != self.selected:
            path.unlink()
            self.printer.send(p.SD_FILE_DELETED.format(name=params.text.strip()))
        else:
            self.printer.send(p.SD_DELETION_FAILED.format(name=params.text.strip()))

    def cmd_M524(self, params: Params) -> None:
        self._close_reader()
        self.selected = None

    # -- writing and printing -----------------------------------------------------------------
    def write_line(self, command: str) -> None:
        """One line received while saving (M28): written, not executed.

        As Marlin's and Prusa's CardReader::write_command: the command, then "\\r\\n".
        """
        assert self._writer is not None
        self._writer.write(command.encode("latin-1") + b"\r\n")

    def _close_reader(self) -> None:
        if self._reader is not None:
            self._reader.close()
        self._reader = None
        self.printing = False

    def step(self) -> bool:
        """Print the next line of the selected file; False when not printing."""
        if not self.printing or self._reader is None:
            return False
        raw = self._reader.readline()
        if not raw:
            self._close_reader()
            self.selected = None
            self.printer.send(p.SD_DONE_PRINTING)
            return False
        self.position += len(raw)
        command = strip_comment(raw.decode("latin-1"))
        if command:
            self.executed.append(command)
            self.printer.execute(command, from_sd=True)
        time.sleep(SD_LINE_S)
        return True
