"""The command-line front: dispatch, exit codes, one-line errors."""

import subprocess
import sys

from gatekeeper.cli import main
from gatekeeper.errors import ModelError


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().err


def test_unknown_command_exits_2():
    proc = subprocess.run([sys.executable, "-m", "gatekeeper", "frobnicate"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "invalid choice" in proc.stderr


def test_version():
    proc = subprocess.run([sys.executable, "-m", "gatekeeper", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0
    assert proc.stdout.startswith("gatekeeper ")


def test_error_message_is_one_line_and_names_the_file():
    err = ModelError("header says 12 faces,\n file holds 3", "parts/a b.stl")
    assert str(err) == "parts/a b.stl: header says 12 faces, file holds 3"
    assert "\n" not in str(err)


def test_an_internal_error_is_one_line_not_a_traceback(tmp_path, monkeypatch, capsys):
    # a bug deep inside a subcommand: the operator sees one line with where it happened
    import gatekeeper.commands.analyze as analyze

    def broken(args):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(analyze, "run", broken)
    monkeypatch.delenv("GATEKEEPER_DEBUG", raising=False)
    assert main(["analyze", str(tmp_path / "x.stl")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "internal error at test_cli.py:" in err and "ZeroDivisionError: division by zero" in err


def test_progress_bar_counts_lines_and_resends_for_printer_print():
    import io

    from gatekeeper.commands.progress import ProgressBar

    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    bar = ProgressBar(stream, delay_s=0.0, unit="lines")
    bar(50, 200, 3)
    bar(200, 200, 4)
    bar.close()
    text = stream.getvalue()
    assert "lines  50/200 [#######" in text and " 25.0%  resends 3" in text
    assert "lines 200/200 [" + "#" * 30 + "] 100.0%  resends 4" in text
    assert text.endswith("\n")


def test_the_process_entry_exits_with_mains_code_and_output_without_a_last_collection(tmp_path):
    """`python -m gatekeeper` (and the console script) run `main`, then freeze the collector so the
    exit skips traversing every object once more; the exit code and the output are main's."""
    probe = ("import atexit, gc, sys\n"
             "atexit.register(lambda: sys.stderr.write(f'frozen {gc.get_freeze_count()}\\n'))\n"
             "from gatekeeper.cli import entry\n"
             "sys.argv = ['gatekeeper', 'analyze', sys.argv[1], '--json']\n"
             "sys.exit(entry())\n")
    model = tmp_path / "missing.stl"
    proc = subprocess.run([sys.executable, "-c", probe, str(model)], capture_output=True, text=True)
    assert proc.returncode == 2 and f"{model}: no such file" in proc.stderr  # main's error line and code
    from gatekeeper.samples import write_samples

    sample = write_samples(tmp_path, with_gcode=False)["good.stl"]
    proc = subprocess.run([sys.executable, "-c", probe, str(sample)], capture_output=True, text=True)
    assert proc.returncode in (0, 1) and proc.stdout.rstrip().endswith("}")  # the whole JSON report
    frozen = int(proc.stderr.split("frozen ")[1].split()[0])
    assert frozen > 10_000  # the analysis' objects, left to the exit
