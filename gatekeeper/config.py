"""Daemon settings: a TOML file validated by pydantic, with errors that name the file, the line and the key.

One place for every daemon default: the pydantic models below. `gatekeeper watch`, `jobs`,
`queue` and `demo` all read a `DaemonConfig`; command-line flags override the file through
`load_config(path, overrides)`.

Example ``gatekeeper.toml``::

    queue = "/var/lib/gatekeeper/queue"
    profile = "prusa-mk4"
    rules = ["/etc/gatekeeper/rules.toml"]

    [printer]
    port = "/dev/ttyACM0"
    machine_type = "Prusa-MK4"
    release = "auto"          # auto | stream | sd | handoff

    [watch]
    settle_s = 2.0
    pairing_wait_s = 10.0

    [notify]
    webhook = "http://localhost:8080/gatekeeper"

    [policy]
    mode = "enforce"          # enforce | advisory (judge and report, release all but safety holds)
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt, ValidationError, field_validator

from gatekeeper.errors import ConfigError
from gatekeeper.profile_selection import AUTO
from gatekeeper.toml_lines import key_lines, line_of
from gatekeeper.port_defaults import BAUD, COMMAND_TIMEOUT_S, is_sim_port

__all__ = [
    "DaemonConfig",
    "PrinterSettings",
    "ResolutionSettings",
    "WatchSettings",
    "AnalysisSettings",
    "NotifySettings",
    "GcodeSettings",
    "HttpSettings",
    "PolicySettings",
    "split_listen",
    "load_config",
    "config_from_text",
]

Units = Literal["mm", "m", "inch", "cm"]  # what one unit of a model file is (models.units.UNITS_MM)
UpAxis = Literal["x", "y", "z"]


# The longest wait a setting may ask for: a week. Longer is a mistake, and near 1e9 s the
# platform's timers overflow (threading.TIMEOUT_MAX): `timeout_s = inf` killed the printer thread.
MAX_WAIT_S = 7 * 86400.0
# The baud rates Linux's termios can set run from B50 to B4000000.
MIN_BAUD, MAX_BAUD = 50, 4_000_000


class _Strict(BaseModel):
    # Unknown keys are errors: a misspelt `pairing_wiat_s` must not silently fall back to a default.
    # inf and nan are no setting's value; booleans are TOML's true/false, never a string ("no").
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class PrinterSettings(_Strict):
    """The one printer this daemon instance drives (one instance per printer: gatekeeper@.service)."""

    port: str | None = None  # a device (/dev/ttyACM0), a pyserial URL, or sim://NAME for the simulator
    baud: StrictInt = Field(BAUD, ge=MIN_BAUD, le=MAX_BAUD)
    name: str = "printer"
    machine_type: str | None = None  # when set, the printer's M115 MACHINE_TYPE must match it
    release: Literal["auto", "stream", "sd", "handoff"] = "auto"  # auto: stream with G-code, handoff without
    require_clear: StrictBool = True  # after a print the printer waits for `gatekeeper printer clear`
    timeout_s: float = Field(COMMAND_TIMEOUT_S, gt=0, le=MAX_WAIT_S)  # per-command timeout of the link
    reconnect_s: float = Field(5.0, gt=0, le=MAX_WAIT_S)  # wait between attempts to reopen a lost port
    sd_poll_s: float = Field(5.0, gt=0, le=MAX_WAIT_S)  # M27 polling interval while an SD print runs


class ResolutionSettings(_Strict):
    """CLI/config resolution values; they beat the printer query and the profile, not the job's G-code."""

    layer_height_mm: float | None = Field(None, gt=0)
    xy_mm: float | None = Field(None, gt=0)
    overlap_mm: float | None = Field(None, gt=0)
    build_volume_mm: list[float] | None = None
    nozzle_diameter_mm: float | None = Field(None, gt=0)

    @field_validator("build_volume_mm")
    @classmethod
    def _three_positive(cls, value: list[float] | None) -> list[float] | None:
        if value is not None and (len(value) != 3 or min(value) <= 0):
            raise ValueError("must be three positive numbers [x, y, z] in mm")
        return value

    def as_cli_dict(self) -> dict[str, Any]:
        """The set values, in the dict form `resolve_resolution(cli=...)` takes."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


class WatchSettings(_Strict):
    settle_s: float = Field(2.0, ge=0, le=MAX_WAIT_S)  # size and mtime stable this long = the file is complete
    pairing_wait_s: float = Field(10.0, ge=0, le=MAX_WAIT_S)  # a model waits this long for its G-code (same stem)
    rescan_s: float = Field(30.0, gt=0, le=MAX_WAIT_S)  # full directory scan, for network shares where inotify misses writes
    poll_s: float = Field(0.2, gt=0, le=MAX_WAIT_S)  # main loop tick
    max_file_mb: float = Field(2048.0, gt=0)  # larger files are held unread


class AnalysisSettings(_Strict):
    homology: Literal["euler", "ripser"] = "euler"
    persistence: StrictBool = False
    supports: StrictBool = False
    units: Units = "mm"
    up: UpAxis = "z"
    timeout_s: float = Field(600.0, gt=0, le=MAX_WAIT_S)  # an analysis running longer is stopped and the job failed
    worker_max_jobs: int = Field(50, gt=0)  # the worker process is replaced after this many jobs (bounded memory)
    workers: int | None = Field(None, ge=1)  # processes per analysis; None: one per core (at most 4) for big models
    # analyses at once; "auto": one per core (cores // workers); memory decides each start (docs/daemon.md)
    jobs: int | Literal["auto"] = "auto"
    reports: list[Literal["html", "png", "json"]] = Field(default_factory=lambda: ["json", "html", "png"])
    toolpaths: StrictBool = True  # a model + G-code pair: analyse both, cross-check them, the G-code decides (false: the model alone decides)

    @field_validator("jobs", mode="before")
    @classmethod
    def _jobs(cls, value: Any) -> Any:
        if value == "auto" or (type(value) is int and value >= 1):  # type(): true is no number of jobs
            return value
        raise ValueError('must be "auto" or a whole number of at least 1 (analyses at once)')


class NotifySettings(_Strict):
    command: str | list[str] | None = None  # run with the job summary JSON on stdin
    webhook: str | None = None  # HTTP POST (multipart: summary JSON + report PNG)
    # "would_hold": a job advisory mode released although it would have been held ([policy])
    on: list[Literal["held", "failed", "interrupted", "cancelled", "released", "done", "awaiting_clear",
                     "would_hold"]] = Field(
        default_factory=lambda: ["held", "failed", "interrupted"]
    )
    timeout_s: float = Field(10.0, gt=0, le=MAX_WAIT_S)

    @field_validator("webhook")
    @classmethod
    def _http_url(cls, value: str | None) -> str | None:
        if value is not None and not re.match(r"^https?://", value):
            raise ValueError("must be an http:// or https:// URL")
        return value


class GcodeSettings(_Strict):
    allow: list[str] = Field(default_factory=list)  # forbidden commands this site allows (e.g. "M500")


class ObjectSettings(_Strict):
    """A plate's objects (docs/plates.md): each labelled object is judged alone."""

    skip_held: StrictBool = False  # print a plate without its held objects where the firmware cancels objects (M486)
    firmware_cancels: StrictBool | None = None  # the firmware takes M486; None: the printer profile's cancel_objects


def split_listen(text: str) -> tuple[str, int]:
    """("127.0.0.1", 5000) for "5000", ("0.0.0.0", 80) for "0.0.0.0:80", ("::1", 5000) for "[::1]:5000".

    Port 0 takes any free port (tests). The host defaults to 127.0.0.1: the web page and API reach other machines only when asked.
    """
    host, sep, port = str(text).strip().rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) < 65536 or (sep and not host):
        raise ValueError(f"{text!r} is not PORT or HOST:PORT (e.g. 127.0.0.1:5000)")
    return host, int(port)


class HttpSettings(_Strict):
    """The daemon's web page and HTTP API (docs/http.md); off unless `listen` is set."""

    listen: str | None = None  # "PORT" or "HOST:PORT"; the host defaults to 127.0.0.1
    max_upload_mb: float = Field(200.0, gt=0)  # a larger upload is refused (413) before it lands in incoming/
    session_hours: float = Field(12.0, gt=0)  # a page login lasts this long

    @field_validator("listen")
    @classmethod
    def _host_port(cls, value: str | None) -> str | None:
        if value is not None:
            split_listen(value)
        return value


class PolicySettings(_Strict):
    """What a hold does: "enforce" holds; "advisory" releases a job held on advice alone (gatekeeper/policy.py)."""

    mode: Literal["enforce", "advisory"] = "enforce"


class DaemonConfig(_Strict):
    """Everything `gatekeeper watch` needs; paths in a file are relative to the file's folder."""

    queue: Path = Path("queue")
    profile: str = AUTO  # "auto": the shipped profile the printer's M115 / M862 answers name (docs/profiles.md)
    rules: list[Path] = Field(default_factory=list)  # empty: rules/default.toml when it exists
    printer: PrinterSettings = Field(default_factory=PrinterSettings)
    resolution: ResolutionSettings = Field(default_factory=ResolutionSettings)
    watch: WatchSettings = Field(default_factory=WatchSettings)
    analysis: AnalysisSettings = Field(default_factory=AnalysisSettings)
    notify: NotifySettings = Field(default_factory=NotifySettings)
    gcode: GcodeSettings = Field(default_factory=GcodeSettings)
    http: HttpSettings = Field(default_factory=HttpSettings)
    policy: PolicySettings = Field(default_factory=PolicySettings)
    objects: ObjectSettings = Field(default_factory=ObjectSettings)
    source: str | None = Field(None, exclude=True)  # the file it was read from (not a key of the file)

    @property
    def uses_simulator(self) -> bool:
        return is_sim_port(self.printer.port)


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> DaemonConfig:
    """Read a daemon config file and apply command-line overrides.

    Parameters
    ----------
    path : path or None
        The TOML file; None = defaults only.
    overrides : dict or None
        Flat overrides from the command line: ``queue``, ``port``, ``profile``, ``rules``
        (a list of paths), ``http`` (HOST:PORT); None values are ignored. They are relative to the working directory.

    Returns
    -------
    DaemonConfig

    Raises
    ------
    ConfigError
        "FILE: line N: KEY: problem" for a syntax error, a wrong type or an unknown key.
    """
    if path is None:
        config = DaemonConfig()
    else:
        file = Path(path)
        try:
            text = file.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ConfigError("no such config file", str(file)) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read: {exc}", str(file)) from None
        config = config_from_text(text, source=str(file))
        base = file.resolve().parent
        config.queue = _relative_to(base, config.queue)
        config.rules = [_relative_to(base, p) for p in config.rules]
        line = line_of(key_lines(text), ("queue",))
        _check_queue_folder(config.queue, f"line {line}: queue" if line else "queue (the default)", str(file))
    config = _apply_overrides(config, overrides or {})
    if (overrides or {}).get("queue") is not None:
        _check_queue_folder(config.queue, "--queue", config.source)
    return config


def _check_queue_folder(folder: Path, key: str, source: str | None) -> None:
    """The queue must be a folder, or not exist yet (the daemon makes it)."""
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{key}: {folder} is not a folder (the queue is a folder the daemon makes)", source)


def config_from_text(text: str, *, source: str = "<config>") -> DaemonConfig:
    """Validate TOML text; errors name `source`, the line and the dotted key."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        # tomllib says "... (at line 3, column 7)"; keep its words, put the line first like every other error.
        match = re.search(r"\(at line (\d+), column \d+\)", str(exc))
        where = f"line {match.group(1)}: " if match else ""
        problem = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(exc))
        raise ConfigError(f"{where}TOML syntax: {problem}", source) from None
    try:
        config = DaemonConfig.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = [part for part in first["loc"]]
        key = ".".join(str(p) for p in loc if isinstance(p, str)) or "(top level)"
        line = line_of(key_lines(text), tuple(p for p in loc if isinstance(p, str)))
        where = f"line {line}: " if line else ""
        message = first["msg"].removeprefix("Value error, ")  # a validator's own sentence, as written
        if first["type"] == "extra_forbidden":
            message = "unknown key"
        more = len(exc.errors()) - 1
        tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        raise ConfigError(f"{where}{key}: {message}{tail}", source) from None
    config.source = source
    return config


def _relative_to(base: Path, value: Path) -> Path:
    value = Path(value).expanduser()
    return value if value.is_absolute() else base / value


def _apply_overrides(config: DaemonConfig, overrides: dict[str, Any]) -> DaemonConfig:
    if overrides.get("queue") is not None:
        config.queue = Path(overrides["queue"]).expanduser()
    if overrides.get("port") is not None:
        config.printer.port = str(overrides["port"])
    if overrides.get("profile") is not None:
        config.profile = str(overrides["profile"])
    if overrides.get("rules"):
        config.rules = [Path(p).expanduser() for p in overrides["rules"]]
    if overrides.get("http") is not None:
        try:
            split_listen(overrides["http"])
        except ValueError as exc:
            raise ConfigError(f"--http: {exc}") from None
        config.http.listen = str(overrides["http"])
    return config
