"""The daemon config: TOML validated by pydantic; every error names the file, the line and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from gatekeeper.config import DaemonConfig, load_config
from gatekeeper.errors import ConfigError

GOOD = """\
queue = "spool"
profile = "prusa-mk4"
rules = ["site.rules.toml"]

[printer]
port = "/dev/ttyACM0"
machine_type = "Prusa-MK4"
release = "sd"

[resolution]
layer_height_mm = 0.25

[watch]
settle_s = 0.5
pairing_wait_s = 3

[notify]
webhook = "http://127.0.0.1:9999/hook"
"""


def test_good_config_loads_with_paths_relative_to_the_file(tmp_path):
    path = tmp_path / "gatekeeper.toml"
    path.write_text(GOOD)
    config = load_config(path)
    assert config.queue == tmp_path / "spool"
    assert config.rules == [tmp_path / "site.rules.toml"]
    assert config.printer.port == "/dev/ttyACM0" and config.printer.release == "sd"
    assert config.resolution.as_cli_dict() == {"layer_height_mm": 0.25}
    assert config.watch.pairing_wait_s == 3.0
    assert config.notify.on == ["held", "failed", "interrupted"]


def test_overrides_beat_the_file(tmp_path):
    path = tmp_path / "gatekeeper.toml"
    path.write_text(GOOD)
    config = load_config(path, {"queue": "other", "port": "sim://x", "profile": None, "rules": ["r.toml"]})
    assert config.queue == Path("other") and config.printer.port == "sim://x"
    assert config.profile == "prusa-mk4" and config.rules == [Path("r.toml")]
    assert config.uses_simulator


def test_analysis_workers_default_to_the_cores_and_take_a_number(tmp_path):
    assert DaemonConfig().analysis.workers is None  # chosen per job from the model's size and the cores
    path = tmp_path / "gk.toml"
    path.write_text("[analysis]\nworkers = 1\n")
    assert load_config(path).analysis.workers == 1


def test_analysis_jobs_default_to_auto_and_take_a_whole_number_or_auto(tmp_path):
    assert DaemonConfig().analysis.jobs == "auto"  # by the cores at start; memory decides each start
    path = tmp_path / "gk.toml"
    path.write_text("[analysis]\njobs = 2\nworkers = 1\n")
    assert load_config(path).analysis.jobs == 2
    for bad in ("0", "1.5", "true", '"all"'):
        path.write_text(f"[analysis]\njobs = {bad}\n")
        with pytest.raises(ConfigError) as info:
            load_config(path)
        assert str(info.value) == (f'{path}: line 2: analysis.jobs: must be "auto" or a whole number of at least 1 '
                                   "(analyses at once)")


def test_defaults_without_a_file():
    config = load_config(None)
    assert config == DaemonConfig()
    assert config.printer.port is None and config.queue == Path("queue")


@pytest.mark.parametrize("text,line,key", [
    ('[printer]\nport = "x"\nbaud = "fast"\n', 3, "printer.baud"),
    ('queue = "q"\n\n[watch]\nsettle_s = 1\npairing_wiat_s = 2\n', 5, "watch.pairing_wiat_s"),
    ('[printer]\nrelease = "teleport"\n', 2, "printer.release"),
    ('[notify]\nwebhook = "ftp://x"\n', 2, "notify.webhook"),
    ('[resolution]\nbuild_volume_mm = [1, 2]\n', 2, "resolution.build_volume_mm"),
    ('colour = "red"\n', 1, "colour"),
    ('[watch]\nsettle_s = -1\n', 2, "watch.settle_s"),
    ('[analysis]\ntimeout_s = 60\nworkers = 0\n', 3, "analysis.workers"),
    ('printer.port = "x"\nprinter.baud = "fast"\n', 2, "printer.baud"),  # dotted keys, no table
])
def test_errors_name_file_line_and_key(tmp_path, text, line, key):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: line {line}: {key}:"), message
    assert "\n" not in message


def test_toml_syntax_error_names_the_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('queue = "q"\n[printer\nport = 1\n')
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: line 2: TOML syntax")


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "absent.toml")


def test_cli_reports_config_errors_in_one_line(tmp_path, capsys):
    from gatekeeper.cli import main

    path = tmp_path / "bad.toml"
    path.write_text('[printer]\nbaud = "fast"\n')
    code = main(["watch", "--config", str(path), "--once"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0 and "line 2: printer.baud" in err and str(path) in err


def test_the_shipped_example_config_is_valid():
    example = Path(__file__).resolve().parents[1] / "systemd" / "gatekeeper.toml"
    config = load_config(example)
    assert config.printer.port.startswith("/dev/serial/by-id/")
    assert str(config.queue) == "/var/lib/gatekeeper/queue" and config.printer.release == "auto"


def test_the_cli_and_the_daemon_wait_for_the_printer_alike():
    """One set of port defaults (gatekeeper.port_defaults) for `gatekeeper printer` and the daemon."""
    import argparse
    import inspect

    from gatekeeper import port_defaults
    from gatekeeper.commands.printer import _port_arguments
    from gatekeeper.config import PrinterSettings
    from gatekeeper.printer.link import PrinterLink

    parser = argparse.ArgumentParser()
    _port_arguments(parser)
    cli = parser.parse_args(["--port", "sim://x"])
    daemon = PrinterSettings()
    link = inspect.signature(PrinterLink.open).parameters
    assert cli.timeout == daemon.timeout_s == link["timeout_s"].default == port_defaults.COMMAND_TIMEOUT_S
    assert cli.baud == daemon.baud == link["baud"].default == port_defaults.BAUD
    assert cli.connect_timeout == link["boot_timeout_s"].default == port_defaults.CONNECT_TIMEOUT_S
    assert port_defaults.is_sim_port("sim://x") and not port_defaults.is_sim_port("/dev/ttyACM0")
