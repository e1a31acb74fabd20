"""Named API keys: one per person or tool, stored hashed in the queue's state directory (mode 0600).

A key is 32 random bytes (URL-safe base64, prefixed ``gk_``) shown once when it is made. Only
its SHA-256 is kept: a key has 256 bits of entropy, so a slow password hash would add nothing.
The file is re-read when its mtime changes, so `gatekeeper http key add` works while the
daemon runs.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import secrets
import time
from pathlib import Path

from gatekeeper.errors import ConfigError

__all__ = ["KeyStore", "KEYS_FILE", "valid_key_name"]

KEYS_FILE = "http-keys.json"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._@-]{0,63}$")


def valid_key_name(name: str) -> str:
    """`name` when it is 1-64 letters, digits, ``. _ @ -`` (it is journaled as the actor); else ConfigError."""
    if not _NAME.match(name or ""):
        raise ConfigError(f"key name {name!r}: use 1-64 letters, digits, '.', '_', '@' or '-'")
    return name


def _digest(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8", "replace")).hexdigest()


class KeyStore:
    """The keys of one queue: ``<queue>/http-keys.json`` = {"keys": [{name, sha256, created}]}."""

    def __init__(self, state_dir: str | Path):
        self.path = Path(state_dir) / KEYS_FILE
        self._stamp: tuple[int, int] | None = None
        self._by_digest: dict[str, str] = {}

    def _read(self) -> list[dict]:
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return []
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read the API keys: {exc}", str(self.path)) from None
        return list(data.get("keys", []))

    def _write(self, keys: list[dict]) -> None:
        temp = self.path.with_name(f".{KEYS_FILE}.{os.getpid()}.tmp")
        fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump({"keys": keys}, fh, indent=1)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(temp, 0o600)
        os.replace(temp, self.path)

    def names(self) -> list[dict]:
        """[{name, created}] in the order they were made (never the digests)."""
        return [{"name": k["name"], "created": k.get("created")} for k in self._read()]

    def add(self, name: str) -> str:
        """Make a key for `name` and return it (the only time it is seen); ConfigError when taken."""
        valid_key_name(name)
        keys = self._read()
        if any(k["name"] == name for k in keys):
            raise ConfigError(f"a key named {name!r} exists: remove it first", str(self.path))
        key = "gk_" + secrets.token_urlsafe(32)
        keys.append({"name": name, "sha256": _digest(key), "created": time.time()})
        self._write(keys)
        return key

    def remove(self, name: str) -> None:
        keys = self._read()
        kept = [k for k in keys if k["name"] != name]
        if len(kept) == len(keys):
            raise ConfigError(f"no key named {name!r}", str(self.path))
        self._write(kept)

    def _refresh(self) -> None:
        try:
            st = os.stat(self.path)
            stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        except FileNotFoundError:
            stamp = None
        if stamp != self._stamp:
            self._by_digest = {k["sha256"]: k["name"] for k in (self._read() if stamp else [])}
            self._stamp = stamp

    def check(self, key: str | None) -> str | None:
        """The name of the key `key`, or None (wrong, removed or empty)."""
        if not key:
            return None
        self._refresh()
        wanted = _digest(key.strip())
        for digest, name in self._by_digest.items():  # compare_digest: no timing hint of a near miss
            if hmac.compare_digest(digest, wanted):
                return name
        return None

    def known(self, name: str) -> bool:
        """True while a key of that name exists (a page session ends when its key is removed)."""
        self._refresh()
        return name in self._by_digest.values()
