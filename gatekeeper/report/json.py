"""The report as JSON: the AnalysisReport pydantic model dumped (schema "gatekeeper.analysis/1")."""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import BinaryIO, Callable

from gatekeeper.results import AnalysisReport

__all__ = ["write_json", "write_atomic"]


def write_atomic(path: str | Path, data: bytes | Callable[[BinaryIO], None]) -> None:
    """Write `data` (bytes, or a function writing to the open binary file) to `path` through a
    temporary file in the same folder and a rename.

    A reader (the daemon's reports/ folder served to a phone, a notifier) never sees a
    half-written file; the folder is created when missing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    # os.open with 0o666 honours the umask (mkstemp's 0600 would hide reports from a web server)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(report: AnalysisReport, path: str | Path) -> None:
    """Write the report's published JSON form (key "schema"; NaN/inf as null), indented."""
    def write(fh: BinaryIO) -> None:  # streamed: a resin job's JSON is hundreds of MB
        report.write_json(fh, indent=2)
        fh.write(b"\n")

    write_atomic(path, write)
