"""`gatekeeper analyze` end to end on models made in code: verdicts, reasons, exit codes.

Most runs call the CLI's `main` in this process (the same argument parsing, error handling
and output as the console script, without paying interpreter start-up per test); a few run
the real console entry point in a subprocess.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from gatekeeper.cli import main
from test_analysis_shapes import (
    box,
    box_surface_points,
    island_model,
    leaky_box,
    plate_points,
    two_bodies,
    washer,
    write_mesh,
    write_xyz,
)

FAST = ["--layer-height", "1.0", "--xy-resolution", "1.0"]  # 0.5 mm overlap by default


def analyze(capsys, *argv) -> tuple[int, dict | str, str]:
    """Run `gatekeeper analyze ARGV`; (exit code, parsed JSON or stdout text, stderr)."""
    code = main(["analyze", *map(str, argv)])
    out, err = capsys.readouterr()
    if "--json" in argv and code in (0, 1):
        return code, json.loads(out), err
    return code, out, err


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = tmp_path_factory.mktemp("shapes")
    return {
        "box": write_mesh(box((20, 20, 10)), folder / "box.stl"),
        "leaky": write_mesh(leaky_box((20, 20, 10)), folder / "leaky.stl"),
        "washer": write_mesh(washer(10, 4, 3), folder / "washer.stl"),
        "island": write_mesh(island_model(), folder / "island.stl"),
        "two": write_mesh(two_bodies(), folder / "two.stl"),
        "cloud": write_xyz(box_surface_points((20, 16, 10), 0.25), folder / "cloud.xyz"),
        "plate": write_xyz(plate_points((30, 20), 0.25), folder / "plate.xyz"),
        "tiny": write_mesh(box((0.05, 0.04, 0.03)), folder / "tiny.stl"),
        "huge": write_mesh(box((300, 20, 20)), folder / "huge.stl"),
    }


def test_watertight_box_is_released(models, capsys):
    code, rep, err = analyze(capsys, models["box"], *FAST, "--json")
    assert code == 0 and err == ""
    assert rep["verdict"]["decision"] == "release" and rep["verdict"]["reasons"] == []
    assert rep["empty"]["watertight"] is True and rep["empty"]["leaks"] == []
    assert rep["empty"]["enclosed_regions"] >= 1 and rep["empty"]["inside_method"] == "mesh"
    assert rep["filled"]["bodies"] == 1 and rep["filled"]["islands"] == 0
    assert rep["solid"]["bodies"] == 1 and rep["solid"]["cycles"] == 0 and rep["solid"]["holes"] == 0
    assert rep["layers"] == 11  # layer i is [i, i + 1) mm: the top face at z = 10 opens layer 10
    assert rep["model"]["densified"] is True and rep["model"]["points"] > rep["model"]["vertices"]
    assert rep["reference"]["manifold"] is True and rep["reference"]["agrees"] is True


def test_leaky_box_is_held_naming_the_open_wall(models, capsys):
    code, rep, _ = analyze(capsys, models["leaky"], *FAST, "--json")
    assert code == 1
    assert rep["empty"]["watertight"] is False
    leaks = rep["empty"]["leaks"]
    assert leaks and all(18.0 <= leak["x_mm"] <= 21.0 for leak in leaks)  # the open face is x = 20
    assert all(0 <= leak["y_mm"] <= 20 and 0 <= leak["layer"] < 10 for leak in leaks)
    (reason,) = [r for r in rep["verdict"]["reasons"] if "air inside" in r]
    found = re.match(r"watertight: air inside reaches the outside at layer (\d+) \(z ([\d.]+) mm\) near x ([\d.]+), y ([\d.]+)",
                     reason)
    assert found, reason
    layer, z, x, y = int(found[1]), float(found[2]), float(found[3]), float(found[4])
    assert 18.0 <= x <= 21.0 and 0.0 <= y <= 20.0
    assert z == pytest.approx(layer * 1.0)
    assert rep["reference"]["manifold"] is False


def test_washer_prints_one_ring_with_one_hole_per_layer(models, capsys):
    code, rep, _ = analyze(capsys, models["washer"], "--layer-height", "0.5", "--xy-resolution", "0.5", "--json")
    assert code == 0
    solid = rep["solid"]
    assert solid["bodies"] == 1 and solid["islands"] == 0
    for layer in solid["layers"]:
        assert [c["holes"] for c in layer["components"]] == [1], layer
    # the shell view: outer and inner wall are separate rings except where the faces close them
    assert rep["filled"]["max_components_per_layer"] >= 1
    assert rep["reference"]["genus"] == 1


def test_floating_part_is_an_island_and_held(models, capsys):
    code, rep, _ = analyze(capsys, models["island"], *FAST, "--json")
    assert code == 1
    islands = rep["solid"]["island_nodes"]
    assert len(islands) == 1
    # the cube spans x, y 7-13 mm and starts at z 8 mm: layer 8, or 7 through the overlap band
    assert islands[0]["layer"] in (7, 8)
    assert 7.0 <= islands[0]["x_mm"] <= 13.0 and 7.0 <= islands[0]["y_mm"] <= 13.0
    (reason,) = rep["verdict"]["reasons"]
    assert f"starts in mid-air at layer {islands[0]['layer']}" in reason


def test_supports_turn_the_island_into_a_warning(models, capsys):
    code, rep, _ = analyze(capsys, models["island"], *FAST, "--supports", "--json")
    assert code == 0
    assert rep["verdict"]["reasons"] == []
    assert any("mid-air" in w and "supports" in w for w in rep["verdict"]["warnings"])


def test_two_bodies_on_the_bed_are_released(models, capsys):
    code, rep, _ = analyze(capsys, models["two"], *FAST, "--json")
    assert code == 0
    assert rep["solid"]["bodies"] == 2 and rep["solid"]["islands"] == 0
    assert rep["filled"]["max_components_per_layer"] == 2


def test_dense_point_cloud_of_a_closed_box_is_watertight(models, capsys):
    code, rep, _ = analyze(capsys, models["cloud"], *FAST, "--json")
    assert code == 0
    assert rep["model"]["faces"] is None and rep["model"]["densified"] is False
    assert rep["empty"]["inside_method"] == "point-cloud"
    assert rep["empty"]["watertight"] is True and rep["empty"]["enclosed_regions"] >= 1
    assert rep["reference"]["applicable"] is False and rep["reference"]["status"] == "not applicable"


def test_thin_scanned_plate_is_undetermined_and_warned(models, capsys):
    code, rep, _ = analyze(capsys, models["plate"], *FAST, "--json")
    assert code == 0
    assert rep["empty"]["watertight"] is None
    assert any("could not be decided" in w for w in rep["verdict"]["warnings"])


def test_tiny_model_is_held_as_a_unit_mistake_and_units_fix_it(models, capsys):
    code, rep, _ = analyze(capsys, models["tiny"], "--json")
    assert code == 1 and rep["layers"] == 0
    assert "under 1 mm" in rep["verdict"]["reasons"][0]
    code, rep, _ = analyze(capsys, models["tiny"], "--units", "m", *FAST, "--json")  # 50 x 40 x 30 mm
    assert code == 0 and rep["layers"] in (30, 31)  # 30 mm high, give or take the m -> mm rounding


def test_model_larger_than_the_build_volume_is_held(models, capsys):
    code, text, _ = analyze(capsys, models["huge"], *FAST)
    assert code == 1
    assert "HOLD" in text and "larger than the build volume" in text and "200 x 200 x 200" in text


def test_cells_per_layer_are_capped_with_a_one_line_error(models, capsys):
    code, out, err = analyze(capsys, models["box"], "--xy-resolution", "0.002", "--layer-height", "1")
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert "box.stl" in err and "cells per layer" in err and "--xy-resolution" in err


def test_human_summary_names_every_part_of_the_result(models, capsys):
    code, text, err = analyze(capsys, models["leaky"], *FAST, "--overlap", "0.3")
    assert code == 1 and err == ""
    for needle in ("leaky.stl", "layer 1 mm (cli)", "xy 1 mm (cli)", "overlap 0.3 mm (cli)",
                   "build volume 200 x 200 x 200 mm (default)", "layers       11", "holes/layer",
                   "watertight: NO", "leaks", "reference    manifold3d", "verdict      HOLD",
                   "reason:  watertight: air inside reaches the outside"):
        assert needle in text, needle


def test_quiet_prints_the_verdict_line_only(models, capsys):
    code, text, err = analyze(capsys, models["island"], *FAST, "--quiet")
    assert code == 1 and err == ""
    (line,) = text.strip().splitlines()
    assert line.startswith("HOLD: ") and "island.stl" in line and "mid-air" in line


def test_graph_file_holds_both_mapper_graphs_as_node_link_json(models, capsys, tmp_path):
    out = tmp_path / "graphs.json"
    code, rep, _ = analyze(capsys, models["washer"], "--layer-height", "0.5", "--xy-resolution", "0.5",
                           "--graph", out, "--json")
    assert code == 0
    doc = json.loads(out.read_text())
    assert len(doc["filled"]["nodes"]) == rep["filled"]["nodes"]
    assert len(doc["filled"]["links"]) == rep["filled"]["edges"]
    assert len(doc["empty"]["nodes"]) == rep["empty"]["nodes"]
    assert len(doc["solid"]["nodes"]) == rep["solid"]["nodes"]
    node = doc["filled"]["nodes"][0]
    assert {"layer", "z_mm", "cells", "holes", "bbox_mm"} <= set(node)
    assert {"outside", "region"} <= set(doc["empty"]["nodes"][0])


def test_ripser_and_persistence_agree_with_the_fast_path(models, capsys):
    _, fast, _ = analyze(capsys, models["washer"], "--layer-height", "0.5", "--xy-resolution", "0.5", "--json")
    code, slow, _ = analyze(capsys, models["washer"], "--layer-height", "0.5", "--xy-resolution", "0.5",
                            "--homology", "ripser", "--persistence", "--json")
    assert code == 0 and slow["homology"] == "ripser"
    for view in ("filled", "solid"):
        assert [[c["holes"] for c in l["components"]] for l in fast[view]["layers"]] == \
               [[c["holes"] for c in l["components"]] for l in slow[view]["layers"]]
    sized = [c for l in slow["solid"]["layers"] for c in l["components"] if c["holes"]]
    assert sized and all(len(c["hole_sizes"]) == c["holes"] for c in sized)
    inner_area = 3.14159 * 4 ** 2  # the washer's hole, r 4 mm
    for c in sized:
        assert 0.5 * inner_area < c["hole_sizes"][0]["area_mm2"] < 1.5 * inner_area


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("argv", [
    ["--layer-height", "0.2", "--overlap", "0.3"],      # overlap >= layer height
    ["--layer-height", "0.2", "--overlap", "0.2"],
    ["--overlap", "0"],
    ["--layer-height", "-1"],
    ["--xy-resolution", "abc"],
    ["--homology", "gudhi"],
    ["--up", "w"],
    ["--units", "furlong"],
    ["--profile", "no-such-printer"],
])
def test_bad_arguments_exit_2_with_one_line(models, capsys, argv):
    with pytest.raises(SystemExit) as exc_info:  # argparse errors exit by raising SystemExit(2)
        code = main(["analyze", str(models["box"]), *argv])
        raise SystemExit(code)
    assert exc_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err and "Traceback" not in err
    # argparse prints its usage, then one line; our own checks print just the one line
    last = err.splitlines()[-1]
    assert last.startswith("gatekeeper analyze: ")
    assert argv[-1] in last or "overlap" in last


@pytest.mark.parametrize("name, content", [
    ("empty.stl", b""),
    ("noise.stl", bytes(range(256)) * 7),
    ("truncated.ply", b"ply\nformat ascii 1.0\nelement vertex 100\nproperty float x\nproperty float y\n"
                      b"property float z\nend_header\n0 0 0\n1 1 1\n"),
    ("nan.xyz", b"0 0 0\nnan 1 1\n2 2 2\n"),
    ("missing.stl", None),
])
def test_bad_files_exit_2_with_one_line_naming_the_file(tmp_path, capsys, name, content):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    code = main(["analyze", str(path), *FAST])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and name in lines[0] and "Traceback" not in err


def test_gcode_is_routed_to_the_toolpath_analysis(tmp_path, capsys):
    from gatekeeper.gcode.synth import SliceJob, box as box_outline, write_gcode

    good = write_gcode(SliceJob(box_outline(12, 12), height_mm=2.0), tmp_path / "good.gcode")
    code, rep, _ = analyze(capsys, good, "--json")
    assert code == 0 and rep["model"]["format"] == "gcode"
    assert rep["resolution"]["sources"]["layer_height_mm"].startswith("gcode")  # the job's own settings win
    gap = write_gcode(SliceJob(box_outline(12, 12), height_mm=2.0, gap=(5, 94.0, 100.0)), tmp_path / "gap.gcode")
    code, rep, _ = analyze(capsys, gap, "--json")
    assert code == 1 and any("air inside reaches the outside" in r for r in rep["verdict"]["reasons"])
    broken = tmp_path / "broken.gcode"
    broken.write_bytes(b"\x00\xff" * 50)
    code, out, err = analyze(capsys, broken)
    assert code in (1, 2)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and "broken.gcode" in err


# --------------------------------------------------------------------------- the real process


def test_console_script_exit_codes_and_lazy_imports(models):
    """A point-cloud run imports neither trimesh nor manifold3d (start-up cost on a print host)."""
    probe = ("import sys; from gatekeeper.cli import main; code = main(sys.argv[1:]); "
             "print(code, *(m in sys.modules for m in ('trimesh', 'manifold3d', 'ripser')))")
    proc = subprocess.run([sys.executable, "-c", probe, "analyze", str(models["cloud"]), *FAST, "--quiet"],
                          capture_output=True, text=True, timeout=60)
    last = proc.stdout.strip().splitlines()[-1].split()
    assert last == ["0", "False", "False", "False"], proc.stdout + proc.stderr
    proc = subprocess.run([sys.executable, "-m", "gatekeeper", "analyze", str(models["island"]), *FAST, "--quiet"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and proc.stderr == ""  # stderr is no terminal: no progress bar
    proc = subprocess.run([sys.executable, "-m", "gatekeeper", "analyze", "/nonexistent/part.stl"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "part.stl" in proc.stderr
