"""A gzip bomb is refused before it inflates to a big peak (issue 12, item 10).

The bomb is a binary STL whose header promises 12 million facets, all zeros: 600 MB that gzip
to well under 1 MB. `gatekeeper analyze` must refuse it with one line, and its process must
never hold more than a small multiple of the inflation bound (GZIP_HONEST_RATIO times the
compressed size). The peak is read from the kernel (ru_maxrss of the finished child).
"""

from __future__ import annotations

import gzip
import subprocess
import sys

from gatekeeper.models.load import GZIP_HONEST_RATIO

FACETS = 12_000_000


def _write_bomb(path) -> int:
    block = bytes(16 << 20)
    left = 50 * FACETS
    with gzip.open(path, "wb", compresslevel=6) as fh:
        fh.write(bytes(80) + FACETS.to_bytes(4, "little"))
        while left:
            fh.write(block[: min(left, len(block))])
            left -= min(left, len(block))
    return path.stat().st_size


def test_a_stl_gz_bomb_is_refused_with_one_line_and_a_small_peak(tmp_path):
    bomb = tmp_path / "bomb.stl.gz"
    compressed = _write_bomb(bomb)
    assert compressed * GZIP_HONEST_RATIO < 100e6  # the bound this test relies on is small
    done = subprocess.run([sys.executable, "-c", _MEASURED, sys.executable, "-m", "gatekeeper", "analyze", str(bomb),
                           "--quiet"], capture_output=True, text=True, timeout=600)
    code, peak_kib = (int(v) for v in done.stdout.split()[-2:])
    assert code == 2, done.stderr
    # the interpreter and numpy take ~60-120 MiB; the 600 MB inflated would be far above this
    assert peak_kib < 400 * 1024, f"peak {peak_kib / 1024:.0f} MiB"
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "bomb.stl.gz" in lines[0] and "gzip bomb" in lines[0], lines


# Runs argv[1:] and prints its exit code and peak RSS (KiB): this process has no other children.
_MEASURED = """
import resource, subprocess, sys
code = subprocess.run(sys.argv[1:]).returncode
print(code, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""
