"""Which printer profile a job is judged with: the configured one, or (``auto``) the one the printer names.

With ``profile = "auto"`` the printer's own answers pick a shipped profile: M115's
MACHINE_TYPE against each profile's ``machine_type`` and ``machine_aliases``, then Prusa's
M862.3 Q (printer model) and M862.2 Q (printer type code). Names are compared with case,
spaces, hyphens and underscores ignored ("Ender-3 V2" = "ENDER3V2"). Nothing matched, a
Klipper printer (its M115 names no machine type) or no answer at all gives ``generic``, and
the choice says why. docs/profiles.md lists the aliases and the precedence.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from gatekeeper.profile import DEFAULT_PROFILE, PrinterProfile, list_profiles, load_profile

__all__ = ["AUTO", "ProfileChoice", "choose_profile", "match_printer", "same_machine_name"]

AUTO = "auto"  # the config's default: let the printer say what it is


@dataclass(frozen=True)
class ProfileChoice:
    """The profile a job is judged with, and where the choice came from.

    Attributes
    ----------
    profile : PrinterProfile or None
        None when ``auto`` matched nothing: the generic figures then stand in only as the
        defaults, below what the printer reports (its M115 area:, its M862.1 nozzle), and no
        profile's limits are checked against the G-code.
    source : str
        One line for reports and `jobs show`: "configured", "auto: M115 MACHINE_TYPE 'Ender-3 V2'",
        "auto: Klipper's M115 names no machine type ..." (with the generic profile).
    matched : bool
        True when a printer answer picked the profile (False for configured and generic).
    """

    profile: PrinterProfile | None
    source: str
    matched: bool = False

    @property
    def name(self) -> str:
        """The profile's name; "generic" when auto matched nothing."""
        return self.profile.name if self.profile is not None else DEFAULT_PROFILE


def same_machine_name(a: str | None, b: str | None) -> bool:
    """Two machine names are the same when they agree without case, spaces, hyphens and underscores."""
    return bool(a and b) and _key(a) == _key(b)


def _key(name: str) -> str:
    return re.sub(r"[\s_\-]+", "", name).casefold()


def choose_profile(configured: str | None, printer_info: dict | None) -> ProfileChoice:
    """The profile for a job: `configured` unless it is ``auto`` (or None), else what the printer names.

    Parameters
    ----------
    configured : str or None
        The config's (or a job's) ``profile``: a name, a file, or "auto".
    printer_info : dict or None
        ``PrinterInfo.model_dump()`` of the connected printer (None: not connected yet).

    Returns
    -------
    ProfileChoice

    Raises
    ------
    ProfileError
        A configured profile that does not load (unknown name, bad file).
    """
    if configured and configured != AUTO:
        return ProfileChoice(load_profile(configured), "configured")
    found = match_printer(printer_info)
    if isinstance(found, ProfileChoice):
        return found
    return ProfileChoice(None, f"auto: {found}")


def match_printer(printer_info: dict | None) -> "ProfileChoice | str":
    """The shipped profile the printer's answers name, or a sentence saying why none does."""
    info = printer_info or {}
    if not info:
        return "the printer has not answered M115 yet"
    profiles = [load_profile(name) for name in list_profiles() if name != DEFAULT_PROFILE]
    machine = info.get("machine_type")
    answers = [("M115 MACHINE_TYPE", machine, lambda p: [p.machine_type, *p.machine_aliases]),
               ("M862.3 Q printer model", info.get("printer_model"), lambda p: [p.printer_model]),
               ("M862.2 Q printer type", info.get("printer_type"), lambda p: [str(t) for t in p.printer_types])]
    for command, answer, names in answers:
        if answer is None or answer == "":
            continue
        for profile in profiles:
            if any(_same(str(answer), name, command) for name in names(profile)):
                return ProfileChoice(profile, f"auto: {command} '{answer}'", matched=True)
    if machine:
        return f"no shipped profile matches machine type '{machine}'"
    if info.get("firmware") == "klipper":
        return "Klipper's M115 names no machine type; its printer.cfg is not reported over serial"
    return "the printer's M115 names no machine type"


def _same(answer: str, name: str | None, command: str) -> bool:
    if not name:
        return False
    if command.startswith("M862.3"):  # PrusaSlicer's "MK4IS" runs on the printer that says "MK4"
        from gatekeeper.gcode.checks import same_printer_model

        return same_printer_model(answer, name)
    return same_machine_name(answer, name)
