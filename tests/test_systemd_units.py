"""The systemd units: valid for systemd itself, hardened, and starting a command gatekeeper accepts."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from programs import require_program

UNITS = Path(__file__).resolve().parents[1] / "systemd"
GATEKEEPER_BIN = Path(sys.executable).with_name("gatekeeper")


def _directives(path: Path) -> dict[str, list[str]]:
    """key -> values in order (systemd allows repeated keys such as DeviceAllow=)."""
    out: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        out.setdefault(key.strip(), []).append(value.strip())
    return out


@pytest.mark.parametrize("unit", ["gatekeeper.service", "gatekeeper@.service"])
def test_unit_is_hardened_and_runs_as_dialout_user(unit):
    d = _directives(UNITS / unit)
    assert d["User"] == ["gatekeeper"]
    assert "dialout" in d["SupplementaryGroups"][0].split()
    for key, value in [("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"), ("ProtectHome", "yes"),
                       ("PrivateTmp", "yes"), ("DevicePolicy", "closed"), ("KillSignal", "SIGTERM")]:
        assert d[key] == [value], key
    assert d["StateDirectory"][0].startswith("gatekeeper")
    # only serial devices are reachable
    assert d["DeviceAllow"] and all(v.startswith("char-tty") and v.endswith(" rw") for v in d["DeviceAllow"])
    assert d["StandardOutput"] == ["journal"]
    # the port locks live where the hardened service may write and every instance looks
    env = dict(v.split("=", 1) for v in d["Environment"])
    assert env["GATEKEEPER_LOCK_DIR"] == "/run/" + d["RuntimeDirectory"][0]


@pytest.mark.parametrize("unit", ["gatekeeper.service", "gatekeeper@.service"])
def test_the_unit_lets_the_daemon_listen_only_on_the_web_port(unit):
    import tomllib

    from gatekeeper.config import split_listen

    d = _directives(UNITS / unit)
    assert d["SocketBindDeny"] == ["any"] and len(d["SocketBindAllow"]) == 1
    low, _, high = d["SocketBindAllow"][0].removeprefix("tcp:").partition("-")
    example = tomllib.loads((UNITS / "gatekeeper.toml").read_text().replace("# listen", "listen"))
    host, port = split_listen(example["http"]["listen"])
    assert host == "127.0.0.1" and int(low) <= port <= int(high or low)


@pytest.mark.parametrize("unit", ["gatekeeper.service", "gatekeeper@.service"])
def test_execstart_is_a_watch_command_gatekeeper_parses(unit):
    import argparse

    from gatekeeper.commands import watch

    argv = shlex.split(_directives(UNITS / unit)["ExecStart"][0])
    assert argv[0].endswith("/gatekeeper") and argv[1] == "watch"
    parser = argparse.ArgumentParser()
    watch.add_arguments(parser)
    args = parser.parse_args(argv[2:])
    assert str(args.config).startswith("/etc/gatekeeper/")
    # the queue is inside the StateDirectory, the only writable place under ProtectSystem=strict
    state_dir = _directives(UNITS / unit)["StateDirectory"][0]
    assert str(args.queue).startswith(f"/var/lib/{state_dir}/")
    if unit.startswith("gatekeeper@"):
        assert "%i" in str(args.config) and "%i" in str(args.queue)


@pytest.mark.parametrize("unit,as_name", [("gatekeeper.service", "gatekeeper.service"),
                                          ("gatekeeper@.service", "gatekeeper@mk4.service")])
def test_systemd_analyze_verify_accepts_the_unit(tmp_path, unit, as_name):
    require_program("systemd-analyze", package="systemd")
    # the unit names /usr/local/bin/gatekeeper; verify checks the binary exists, so point it at this venv's
    text = (UNITS / unit).read_text().replace("/usr/local/bin/gatekeeper", str(GATEKEEPER_BIN))
    target = tmp_path / as_name
    target.write_text(text)
    proc = subprocess.run(["systemd-analyze", "verify", str(target)], capture_output=True, text=True, timeout=60)
    problems = [line for line in (proc.stdout + proc.stderr).splitlines() if as_name in line]
    assert proc.returncode == 0 and not problems, proc.stdout + proc.stderr


def test_verify_catches_a_broken_directive(tmp_path):
    """The check above can fail: a misspelt value is reported."""
    text = (UNITS / "gatekeeper.service").read_text().replace("/usr/local/bin/gatekeeper", str(GATEKEEPER_BIN))
    target = tmp_path / "gatekeeper.service"
    target.write_text(text.replace("ProtectSystem=strict", "ProtectSystem=strikt"))
    proc = subprocess.run(["systemd-analyze", "verify", str(target)], capture_output=True, text=True, timeout=60)
    assert "ProtectSystem" in proc.stderr or "protect system" in proc.stderr.lower()
