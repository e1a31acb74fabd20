"""The analysis settings a person can give one job when mending it: units, up, scale, profile, supports, rules.

One typed object (`JobSettings`) for `gatekeeper jobs retry N --units m`, the journal (a job's
`settings`) and the web page, so the three cannot drift apart. A setting left None keeps the
daemon's configured value. `retry_hints` turns a hold reason into the retry command that
would fix it.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from gatekeeper.config import Units, UpAxis
from gatekeeper.errors import GatekeeperError

__all__ = ["JobSettings", "add_retry_arguments", "settings_from_args", "retry_hints"]


class JobSettings(BaseModel):
    """One job's analysis settings, over the daemon's config; None = the config's value.

    Attributes
    ----------
    units : {"mm", "cm", "m", "inch"} or None
        What one unit of the model file is (a 3MF's own unit still wins).
    up : {"x", "y", "z"} or None
        The file's up axis.
    scale_to_height_mm : float > 0 or None
        Scale the model uniformly to this height (mm).
    profile : str or None
        A shipped profile name or a profile file (as in the config's ``profile``).
    supports : bool or None
        Printed with supports: islands warn instead of holding.
    rules : list of str or None
        Rule files used instead of the configured ones.
    """

    model_config = ConfigDict(extra="forbid")

    units: Units | None = None
    up: UpAxis | None = None
    scale_to_height_mm: float | None = Field(None, gt=0)
    profile: str | None = None
    supports: bool | None = None
    rules: list[str] | None = None

    def over(self, older: "JobSettings | None") -> "JobSettings":
        """These settings, with `older`'s for the ones not given here (a second retry keeps the first's)."""
        if older is None:
            return self
        return older.model_copy(update=self.model_dump(exclude_none=True))

    def flags(self) -> str:
        """The settings as `jobs retry` flags ("--units m --supports"); "" when none is set."""
        words = []
        for name, value in self.model_dump(exclude_none=True).items():
            flag = "--" + _FLAGS[name]
            if isinstance(value, bool):
                words.append(flag if value else "--no-supports")
            elif isinstance(value, list):
                words += [f"{flag} {v}" for v in value]
            else:
                words.append(f"{flag} {value:g}" if isinstance(value, float) else f"{flag} {value}")
        return " ".join(words)


_FLAGS = {"units": "units", "up": "up", "scale_to_height_mm": "scale-to-height", "profile": "profile",
          "supports": "supports", "rules": "rules"}


def add_retry_arguments(parser: argparse.ArgumentParser) -> None:
    """The JobSettings flags, for `gatekeeper jobs retry` (and any other command that mends a job)."""
    group = parser.add_argument_group("retry settings (recorded on the job, over the config)")
    group.add_argument("--units", choices=list(Units.__args__), help="what one unit of the model file is")
    group.add_argument("--up", choices=list(UpAxis.__args__), help="the model file's up axis")
    group.add_argument("--scale-to-height", dest="scale_to_height_mm", type=float, metavar="MM",
                       help="scale the model uniformly to this height")
    group.add_argument("--profile", metavar="NAME|PATH", help="printer profile for this job")
    group.add_argument("--supports", action=argparse.BooleanOptionalAction, default=None,
                       help="printed with supports: parts starting in mid-air warn instead of holding")
    group.add_argument("--rules", action="append", metavar="FILE", help="rule file for this job (repeatable)")


def settings_from_args(args: argparse.Namespace) -> JobSettings:
    """The JobSettings the flags of `add_retry_arguments` gave (pydantic checks the values).

    Rule files and a profile given as a file are made absolute: the daemon reads them from
    its own working directory, not the person's.
    """
    values = {name: getattr(args, name, None) for name in JobSettings.model_fields}
    if values["rules"]:
        values["rules"] = [str(Path(r).resolve()) for r in values["rules"]]
    if values["profile"] and Path(values["profile"]).is_file():
        values["profile"] = str(Path(values["profile"]).resolve())
    try:
        return JobSettings(**values)
    except ValidationError as exc:
        error = exc.errors()[0]
        raise GatekeeperError(f"--{_FLAGS[error['loc'][0]]}: {error['msg'].lower()}") from None


# A reason names a flag ("give --units m or --units inch, or --scale-to-height"); a part in
# mid-air is fixed by supports, which the sentence does not name.
_FLAG_IN_REASON = re.compile(r"--(units|up|scale-to-height|profile|rules|supports)\b(?: (?!or\b)([\w.\-/]+))?")
_PLACEHOLDER = {"units": "UNIT", "up": "AXIS", "scale-to-height": "MM", "profile": "NAME", "rules": "FILE"}


def retry_hints(reasons: list[str], job_id: int) -> list[str]:
    """Each hold reason with the `gatekeeper jobs retry` command that would fix it appended, where one can.

    Examples
    --------
    >>> retry_hints(["in metres? (give --units m or --units inch, or --scale-to-height)"], 7)[0].split(" - ")[1]
    'to fix: gatekeeper jobs retry 7 --units m (or --units inch, --scale-to-height MM)'
    """
    out = []
    for reason in reasons:
        options = []
        for flag, value in _FLAG_IN_REASON.findall(reason):
            option = f"--{flag}" + ("" if flag == "supports" else f" {value or _PLACEHOLDER[flag]}")
            if option not in options:
                options.append(option)
        if "mid-air" in reason and "--supports" not in options:
            options.append("--supports")
        if not options or "gatekeeper jobs retry" in reason:
            out.append(reason)
            continue
        command = f"gatekeeper jobs retry {job_id} {options[0]}"
        more = f" (or {', '.join(options[1:])})" if len(options) > 1 else ""
        out.append(f"{reason} - to fix: {command}{more}")
    return out
