"""Config values that cannot work are one-line errors naming the file, the line and the key (issue 12, item 13)."""

from __future__ import annotations

import pytest

from gatekeeper.cli import main
from gatekeeper.config import load_config
from gatekeeper.errors import ConfigError

BAD = [
    ("[printer]\nport = \"sim://\"\ntimeout_s = inf\n", 3, "printer.timeout_s"),
    ("[printer]\nbaud = 1e20\n", 2, "printer.baud"),
    ("[printer]\nbaud = 115200.5\n", 2, "printer.baud"),
    ("[printer]\nrequire_clear = \"no\"\n", 2, "printer.require_clear"),
    ("[analysis]\ntimeout_s = nan\n", 2, "analysis.timeout_s"),
    ("[watch]\n\npoll_s = 1e300\n", 3, "watch.poll_s"),
    ("[analysis]\nsupports = 1\n", 2, "analysis.supports"),
]


@pytest.mark.parametrize("text, line, key", BAD)
def test_a_value_that_cannot_work_is_an_error_with_file_line_and_key(tmp_path, text, line, key):
    path = tmp_path / "gatekeeper.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: line {line}: {key}: ") and "\n" not in message, message


def test_a_queue_that_is_a_regular_file_is_a_config_error(tmp_path, capsys):
    (tmp_path / "queue.txt").write_text("not a folder")
    path = tmp_path / "gatekeeper.toml"
    path.write_text('# the queue\nqueue = "queue.txt"\n[printer]\nport = "sim://"\n')
    with pytest.raises(ConfigError, match=r"line 2: queue: .*queue.txt is not a folder"):
        load_config(path)
    assert main(["watch", "--config", str(path), "--once"]) == 2
    err = capsys.readouterr().err.strip()
    assert "line 2: queue" in err and "internal error" not in err and len(err.splitlines()) == 1
    assert main(["jobs", "list", "--queue", str(tmp_path / "queue.txt")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--queue" in err and "not a folder" in err and "internal error" not in err


def test_the_watch_command_stops_at_start_on_an_infinite_timeout(tmp_path, capsys):
    path = tmp_path / "gatekeeper.toml"
    path.write_text(f'queue = "{tmp_path / "q"}"\n[printer]\nport = "sim://"\ntimeout_s = inf\n')
    assert main(["watch", "--config", str(path), "--once"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{path}: line 4: printer.timeout_s" in err and len(err.splitlines()) == 1
