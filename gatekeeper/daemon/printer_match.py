"""Before a G-code job is sent: its printer checks again, against the printer it goes to.

A job may be judged before the printer answered (``profile = "auto"`` and no answer yet: no
nozzle, printer model, build volume or temperature check could run), or another printer may
answer on the port since. So the printer thread runs the printer-dependent checks
(`gatekeeper.gcode.checks.PRINTER_CHECKS`) on the connected printer's answers and the profile
they select, right before anything is sent. docs/profiles.md, "Before the printer answers".
"""

from __future__ import annotations

import os

__all__ = ["printer_mismatch"]


def printer_mismatch(gcode_path: str | os.PathLike, configured_profile: str | None, info) -> list[str]:
    """Why `gcode_path` must not go to the printer that reported `info` ([] when it may).

    Parameters
    ----------
    gcode_path : path
        The job's claimed G-code.
    configured_profile : str or None
        The job's or the config's ``profile``: a name, a file, or "auto".
    info : PrinterInfo
        What the connected printer answered.

    Returns
    -------
    list of str
        The failed printer checks' sentences, each naming the profile and where it came from.

    Raises
    ------
    GatekeeperError
        The file cannot be read, or the configured profile does not load.
    """
    from gatekeeper.gcode.checks import PRINTER_CHECKS, check_gcode
    from gatekeeper.profile_selection import choose_profile

    choice = choose_profile(configured_profile, info.model_dump())
    results = check_gcode(gcode_path, profile=choice.profile, printer_info=info)
    failed = [r.sentence for r in results if r.name in PRINTER_CHECKS and not r.passed and r.severity == "hold"]
    return [f"against the connected printer (profile {choice.name}, {choice.source}): {s}" for s in failed]
