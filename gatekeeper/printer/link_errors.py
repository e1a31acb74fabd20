"""The errors a PrinterLink raises, and what a stream achieved; imports only gatekeeper.errors."""

from __future__ import annotations

from dataclasses import dataclass

from gatekeeper.errors import PrinterError

__all__ = ["PrinterLinkError", "PrinterUnavailable", "PrinterPortBusy", "PrinterNoAnswer", "PrinterReset",
           "PrinterDisconnected", "PrinterHalted", "PrinterRefused", "ResendLoop", "PrinterTimeout", "StreamResult",
           "Stop"]


class PrinterLinkError(PrinterError):
    """A link failure. `last_acked` counts the lines of the current stream the printer
    acknowledged (0 when none, or outside a stream); `line_no` is the wire line number."""

    def __init__(self, problem: str, port: str | None = None, *, last_acked: int = 0, line_no: int | None = None):
        super().__init__(problem, port)
        self.last_acked = int(last_acked)
        self.line_no = line_no


class PrinterUnavailable(PrinterLinkError):
    """The port cannot be opened (no such device, no permission, a bad URL)."""


class PrinterPortBusy(PrinterUnavailable):
    """Another program (or another link in this process) holds the printer."""


class PrinterNoAnswer(PrinterUnavailable):
    """The port opened, but nothing answered the handshake (wrong baud rate, not a printer)."""


class PrinterReset(PrinterLinkError):
    """The printer reset (``start`` banner): it has forgotten line numbers, positions, heaters."""


class PrinterDisconnected(PrinterLinkError):
    """The port went away (cable, power, the link was closed)."""


class PrinterHalted(PrinterLinkError):
    """The firmware stopped (kill(), thermal protection, Klipper shutdown) and needs a reset."""


class PrinterRefused(PrinterLinkError):
    """The firmware refused a command (Klipper ``!!``): the stream stops there."""


class ResendLoop(PrinterLinkError):
    """The printer asked for the same line more than `max_resends` times (a noisy cable, wrong baud)."""


class PrinterTimeout(PrinterLinkError):
    """No ok and no answer to the recovery probe within the timeout."""


@dataclass
class StreamResult:
    """What a stream achieved: lines acknowledged (of `total`), replays and lost-ok recoveries."""

    lines_acked: int
    resends: int
    recoveries: int
    total: int | None = None
    cancelled: bool = False
    seconds: float = 0.0
    last_line_no: int | None = None  # wire number of the last acknowledged line
    cancelled_by: str | None = None  # "host" (the cancel event) or "printer" (//action:cancel)


class Stop(Exception):
    """Inside the link: why an operation stopped; turned into a PrinterLinkError with the acked count."""

    def __init__(self, kind: str, detail: str = ""):
        super().__init__(kind)
        self.kind = kind
        self.detail = detail
