"""Finding the outside programs some tests drive (slicers, a browser, systemd-analyze).

A developer's machine may lack one: the test then skips, naming the package. CI (CI=true)
installs every one of them in .ci/run, so there a missing program fails the test instead.
"""

from __future__ import annotations

import os
import shutil

import pytest


def require_program(*names: str, package: str) -> str:
    """The path of the first of `names` on PATH; skip (fail under CI=true) when none is."""
    for name in names:
        found = shutil.which(name)
        if found:
            return found
    unavailable(f"{' / '.join(names)} is not installed (apt-get install {package}; .ci/run installs it)")


def unavailable(reason: str) -> None:
    """Skip with `reason`; fail under CI=true, where .ci/run provides every outside program and file."""
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(reason)
    pytest.skip(reason)
