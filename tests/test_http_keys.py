"""Named API keys (`gatekeeper http key add|list|remove`) and the `[http]` settings."""

from __future__ import annotations

import json
import stat

import pytest

from gatekeeper.cli import main
from gatekeeper.config import config_from_text, load_config, split_listen
from gatekeeper.daemon.queue import Queue
from gatekeeper.errors import ConfigError
from gatekeeper.http.keys import KEYS_FILE, KeyStore


def test_keys_are_stored_hashed_with_mode_0600_and_checked_by_name(tmp_path, capsys):
    root = tmp_path / "queue"
    Queue(root).close()
    assert main(["http", "key", "add", "alice", "--queue", str(root)]) == 0
    key = capsys.readouterr().out.splitlines()[0]
    path = root / KEYS_FILE
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    stored = path.read_text()
    assert key not in stored and json.loads(stored)["keys"][0]["name"] == "alice"
    store = KeyStore(root)
    assert store.check(key) == "alice" and store.check(key + "x") is None and store.check("") is None
    assert main(["http", "key", "add", "alice", "--queue", str(root)]) == 2  # a name is one key
    assert "exists" in capsys.readouterr().err
    assert main(["http", "key", "add", "bad name;", "--queue", str(root)]) == 2
    assert main(["http", "key", "list", "--queue", str(root)]) == 0
    assert capsys.readouterr().out.startswith("alice")
    assert main(["http", "key", "remove", "alice", "--queue", str(root)]) == 0
    assert store.check(key) is None and not store.known("alice")  # a running server sees it at once


@pytest.mark.parametrize("text, expected", [("5000", ("127.0.0.1", 5000)), ("0.0.0.0:80", ("0.0.0.0", 80)),
                                            ("[::1]:8080", ("::1", 8080)), ("localhost:0", ("localhost", 0))])
def test_listen_defaults_to_loopback(text, expected):
    assert split_listen(text) == expected


def test_http_settings_are_validated_with_the_line(tmp_path):
    assert config_from_text("").http.listen is None  # off unless asked
    assert config_from_text('[http]\nlisten = "8080"\nmax_upload_mb = 50\n').http.max_upload_mb == 50
    with pytest.raises(ConfigError, match=r"line 2: http.listen"):
        config_from_text('[http]\nlisten = "host:port"\n')
    with pytest.raises(ConfigError, match="--http"):
        load_config(None, {"http": "99999"})
    assert load_config(None, {"http": "127.0.0.1:5001"}).http.listen == "127.0.0.1:5001"
