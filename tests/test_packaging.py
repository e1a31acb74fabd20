"""An operator's `pip install` (a wheel, not the checkout) finds the shipped profiles and rules."""

from __future__ import annotations

import site
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_a_wheel_install_finds_the_shipped_profiles_and_default_rules(tmp_path):
    wheel_dir = tmp_path / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheel_dir), str(ROOT)],
                   check=True, capture_output=True, timeout=300)
    wheel = next(wheel_dir.glob("gatekeeper-*.whl"))
    env_dir = tmp_path / "env"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    target = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                 check=True, capture_output=True, text=True).stdout.strip())
    # the dependencies come from this interpreter's site-packages (no download); a path added by
    # a .pth line does not run that folder's own .pth files, so the editable checkout stays out
    (target / "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", str(wheel)],
                   check=True, capture_output=True, timeout=300)
    probe = (
        "import gatekeeper, gatekeeper.profile as p\n"
        "from gatekeeper.judge import default_rules_path\n"
        "print(gatekeeper.__file__)\n"
        "print(','.join(p.list_profiles()))\n"
        "print(default_rules_path())\n"
    )
    out = subprocess.run([str(python), "-c", probe], check=True, capture_output=True, text=True,
                         cwd=tmp_path, timeout=120).stdout.splitlines()
    assert not out[0].startswith(str(ROOT)), out[0]  # the installed copy, not the checkout
    shipped = sorted(path.stem for path in (ROOT / "profiles").glob("*.toml"))
    assert out[1].split(",") == shipped
    assert out[2].endswith("share/gatekeeper/rules/default.toml")
    assert Path(out[2]).read_text() == (ROOT / "rules" / "default.toml").read_text()
