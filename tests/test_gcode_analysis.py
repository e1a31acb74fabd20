"""Toolpath topology: real PrusaSlicer slices and generated G-code through the shared pipeline."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gatekeeper.gcode import synth
from gatekeeper.errors import ResolutionError
from gatekeeper.crosscheck.summaries import compare_with_model
from gatekeeper.gcode.analysis import analyze_gcode
from gatekeeper.gcode.parse import read_settings
from gatekeeper.gcode.settings import GcodeSettings
from gatekeeper.gcode.source import ToolpathSource, even_odd_mask
from gatekeeper.judge import JudgeOptions, decide, judge_job
from gatekeeper.profile import gcode_level, resolve_resolution
from programs import require_program

PRUSA_CONFIG = """\
layer_height = 0.2
first_layer_height = 0.2
nozzle_diameter = 0.4
printer_model = MK4
perimeters = 2
top_solid_layers = 4
bottom_solid_layers = 3
fill_density = 15%
skirts = 1
bed_shape = 0x0,250x0,250x210,0x210
max_print_height = 220
"""


@pytest.fixture(scope="module")
def base():
    return resolve_resolution()


def judged(path, *, model=None, profile=None):
    """A G-code job (with `model`: a pair) through the judge: the header's resolution, the checks, the default rules."""
    return judge_job(model, path, JudgeOptions(profile=profile))


@pytest.fixture(scope="module")
def prusa_slicer() -> str:
    return require_program("prusa-slicer", package="prusa-slicer")


def _slice(prusa_slicer: str, out: Path, models: dict[str, tuple[Path, list[str]]]) -> dict[str, tuple[Path, Path]]:
    """{name: (model, G-code)}: each model sliced by PrusaSlicer with PRUSA_CONFIG and its extra options."""
    cfg = out / "mk4.ini"
    cfg.write_text(PRUSA_CONFIG)
    paths = {}
    for name, (stl, extra) in models.items():
        gcode = out / f"{name}.gcode"
        subprocess.run([prusa_slicer, "--load", str(cfg), *extra, "--export-gcode", "--output", str(gcode), str(stl)],
                       check=True, capture_output=True, timeout=120)
        paths[name] = (stl, gcode)
    return paths


def _code_box(path: Path) -> Path:
    """A closed 20 mm cube (12 triangles) as binary STL: the calibration cube every slicer ships."""
    import trimesh

    trimesh.creation.box(extents=[20, 20, 20]).export(path)
    return path


@pytest.fixture(scope="module")
def sliced(tmp_path_factory, prusa_slicer):
    """Real PrusaSlicer 2.5 G-code of parts made in code: a 20 mm box and a ring (washer)."""
    import trimesh

    out = tmp_path_factory.mktemp("sliced")
    ring = out / "ring.stl"
    trimesh.creation.annulus(r_min=4, r_max=8, height=5, sections=64).export(ring)
    return _slice(prusa_slicer, out, {"box": (_code_box(out / "box.stl"), []), "ring": (ring, [])})


@pytest.fixture(scope="module")
def sliced_corpus(tmp_path_factory, prusa_slicer, corpus_dir):
    """Real PrusaSlicer 2.5 G-code of real corpus models nobody here drew."""
    # the corpus torus is 3 mm wide: printed 15x, its lowest layers are all overhang perimeters
    models = {"box": (corpus_dir / "prusa__20mmbox-CRLF.stl", []),
              "torus": (corpus_dir / "trimesh__torus.STL", ["--scale", "15"]),
              # CuraEngine's test part: overhangs whose perimeters are partly "Overhang perimeter"
              "cura_test": (corpus_dir / "curaengine__testModel.stl", ["--scale-to-fit", "40,40,30"]),
              # a flat bracket with steps: faces that fall on layer boundaries
              "idler": (corpus_dir / "trimesh__idler_riser.STL", ["--scale-to-fit", "40,40,30"])}
    return _slice(prusa_slicer, tmp_path_factory.mktemp("sliced-corpus"), models)


def test_real_slices_are_sealed_with_the_model_topology(sliced, base):
    box = judged(sliced["box"][1]).report
    assert box.model.format == "gcode"
    assert box.resolution.layer_height_mm == 0.2
    assert box.resolution.sources["layer_height_mm"] == "gcode (; layer_height = 0.2)"
    assert box.resolution.xy_mm == pytest.approx(0.45)  # PrusaSlicer's computed perimeter width
    assert box.empty.inside_method == "toolpaths"
    assert box.empty.watertight is True and box.empty.leaks == []
    assert (box.solid.bodies, box.solid.holes, box.solid.islands) == (1, 0, 0)
    assert box.layers == 100  # 20 mm at 0.2 mm
    assert box.verdict.decision == "release", box.verdict.reasons
    ring = judged(sliced["ring"][1]).report
    assert ring.empty.watertight is True
    assert ring.solid.bodies == 1 and ring.layers == 25
    assert all(len(li.components) == 1 and li.components[0].holes == 1 for li in ring.solid.layers)
    # the skirt is not part of the part: it shows in the notes, not as a second body
    assert any("skirt" in n for n in ring.model.notes)


def _remove_wall(src: Path, dst: Path, layer: int) -> float:
    """Make every perimeter move along the box's right side on `layer` a travel; returns its x."""
    out, cur_type, cur_layer, x, y = [], "", -1, 0.0, 0.0
    right = None
    for line in src.read_text().splitlines():
        if line.startswith(";LAYER_CHANGE"):
            cur_layer += 1
        elif line.startswith(";TYPE:"):
            cur_type = line[6:]
        m = re.match(r"G1 X([-\d.]+) Y([-\d.]+)( E[-\d.]+)?", line)
        if m:
            nx_, ny_ = float(m.group(1)), float(m.group(2))
            if (cur_layer == layer and "erimeter" in cur_type and m.group(3) and abs(nx_ - x) < 1e-6
                    and nx_ > 130 and abs(ny_ - y) > 5):
                line = f"G1 X{nx_} Y{ny_} ; wall removed"
                right = nx_
            x, y = nx_, ny_
        out.append(line)
    dst.write_text("\n".join(out) + "\n")
    assert right is not None, "no right-hand wall found to remove"
    return right


def test_a_removed_wall_segment_is_held_at_its_layer_and_xy(sliced, base, tmp_path):
    broken = tmp_path / "box-open.gcode"
    wall_x = _remove_wall(sliced["box"][1], broken, layer=40)
    rep = judged(broken).report
    assert rep.empty.watertight is False
    assert rep.verdict.decision == "hold"
    layers = {leak.layer for leak in rep.empty.leaks}
    assert layers == {40}
    xs = np.array([leak.x_mm for leak in rep.empty.leaks])
    assert np.all(np.abs(xs - wall_x) < 1.0)
    assert "layer 40" in rep.verdict.reasons[0] and f"x {wall_x:.0f}"[:4] in rep.verdict.reasons[0]


def test_generated_gap_and_arcs(tmp_path, base):
    good = synth.write_gcode(synth.SliceJob(synth.cylinder(6), height_mm=3, arcs="ij"), tmp_path / "cyl.gcode")
    rep = judged(good).report
    assert rep.empty.watertight is True and rep.solid.bodies == 1 and rep.solid.holes == 0
    assert any("arcs" in n for n in rep.model.notes)
    r_form = synth.write_gcode(synth.SliceJob(synth.ring(8, 3), height_mm=2, arcs="r"), tmp_path / "ringr.gcode")
    rep = judged(r_form).report
    assert rep.empty.watertight is True
    assert all(li.components[0].holes == 1 for li in rep.solid.layers)
    # a 2 mm gap through both perimeters of layer 5 of a ring (sparse infill), at its outer wall's +x point
    gap = synth.write_gcode(synth.SliceJob(synth.ring(8, 3), height_mm=2, gap=(5, 108.0, 100.0), gap_radius_mm=1.0),
                            tmp_path / "gap.gcode")
    rep = judged(gap).report
    assert rep.empty.watertight is False
    assert {leak.layer for leak in rep.empty.leaks} == {5}
    assert all(abs(leak.x_mm - 107.5) < 1.2 and abs(leak.y_mm - 100) < 1.2 for leak in rep.empty.leaks)


def test_support_reaches_an_island_and_is_counted_apart(tmp_path, base):
    floating = synth.SliceJob(synth.box(10, 10), height_mm=2, z_start_mm=1.0, support=True)
    rep = judged(synth.write_gcode(floating, tmp_path / "sup.gcode")).report
    view = rep.solid
    assert view.islands == 1 and view.island_nodes[0].supported is True
    assert view.island_nodes[0].layer == 5  # the part starts at z 1.0 = 5 layers of 0.2 mm
    assert rep.verdict.decision == "release"
    assert any("support" in w for w in rep.verdict.warnings)
    assert any("support material:" in n for n in rep.model.notes)
    bare = synth.SliceJob(synth.box(10, 10), height_mm=2, z_start_mm=1.0, support=False)
    rep = judged(synth.write_gcode(bare, tmp_path / "nosup.gcode")).report
    assert rep.verdict.decision == "hold" and rep.solid.island_nodes[0].supported is False
    assert "mid-air at layer 5" in rep.verdict.reasons[0]


def test_source_memory_layout_and_layer_snapping(tmp_path):
    path = synth.write_gcode(synth.SliceJob(synth.box(10, 10), height_mm=1, layer_height_mm=0.25), tmp_path / "b.gcode")
    src = ToolpathSource.from_gcode(path, xy_mm=0.45, layer_height_mm=0.25, extrusion_width_mm=0.45)
    assert src.n_layers == 4 and src.z0_mm == pytest.approx(0.0)
    pts = src.points_in(0.25, 0.5)  # layer 1's material at its middle, and the contacts at z 0.25 and 0.5
    zs = np.unique(np.round(pts[:, 2], 6))
    assert zs.tolist() == [0.25, 0.375]
    assert src.points_in(0.26, 0.49)[:, 2].tolist() == [0.375] * len(src.points_in(0.26, 0.49))
    # material cells are those of the beads' full width: their centres within half a cell of the bounds
    mat = pts[pts[:, 2] > 0.3]
    half = 0.45 / 2 + 1e-9
    assert mat[:, 0].min() >= src.bounds_mm[0, 0] - half and mat[:, 0].max() <= src.bounds_mm[1, 0] + half
    assert src.stats.aux_segments > 0  # skirt
    inside = src.inside_mask(0.375, np.arange(94.5, 105.6, 0.45), np.arange(94.5, 105.6, 0.45))
    assert inside[12, 12] and not inside[0, 0]


def test_even_odd_mask_cuts_holes():
    outer = np.array([[0, 0], [10, 0], [10, 10], [0, 10.0]])
    hole = np.array([[3, 3], [3, 7], [7, 7], [7, 3.0]])
    c = np.arange(0.5, 10)
    m = even_odd_mask([outer, hole], c, c)
    assert m.sum() == 100 - 16 and not m[5, 5] and m[1, 1]


def test_the_header_feeds_resolve_resolution(sliced):
    res = resolve_resolution(cli={"layer_height_mm": 0.3}, gcode=gcode_level(read_settings(sliced["ring"][1])))
    assert res.layer_height_mm == 0.2 and res.sources["layer_height_mm"] == "gcode (; layer_height = 0.2)"
    assert res.xy_mm == pytest.approx(0.45) and res.nozzle_diameter_mm == 0.4


def test_a_user_overlap_must_fit_the_headers_layer_height(base):
    header = GcodeSettings(layer_height_mm=0.2, extrusion_width_mm=0.45,
                           sources={"layer_height_mm": "; layer_height = 0.2"})
    r = resolve_resolution(cli={"layer_height_mm": 0.3}, gcode=gcode_level(header))
    assert r.layer_height_mm == 0.2 and r.overlap_mm == pytest.approx(0.1)  # the default, from the header's height
    with pytest.raises(ResolutionError, match=r"overlap 0.25 mm \(from cli\).*layer height 0.2 mm \(from gcode"):
        resolve_resolution(cli={"layer_height_mm": 0.3, "overlap_mm": 0.25}, gcode=gcode_level(header))
    r = resolve_resolution(gcode=gcode_level(GcodeSettings(nozzle_diameter_mm=0.6,
                                                           sources={"nozzle_diameter_mm": "; nozzle_diameter = 0.6"})))
    assert r.xy_mm == 0.6 and r.sources["xy_mm"].startswith("gcode (; nozzle_diameter = 0.6")


def test_cross_check_with_the_model(sliced, base, tmp_path):
    from gatekeeper.analysis import analyze_file

    stl, gcode = sliced["ring"]
    tool = judged(gcode).report
    res = tool.resolution
    model = analyze_file(stl, resolution=res).report
    same = compare_with_model(model, tool)
    assert same.agrees, same.sentences
    assert same.layers_compared >= 20
    # toolpaths of a different part (a box, no hole) disagree, layer by layer, in words
    other = judged(sliced["box"][1]).report
    diff = compare_with_model(model, other)
    assert not diff.agrees
    assert diff.sentences == [f"layers 1-{model.layers - 2}: the model has one hole, the toolpaths none"]
    pair = judged(gcode, model=stl).report  # the pair: aligned on the bed, compared copy by copy
    assert pair.verdict.decision == "release" and pair.cross_check.agrees is True, pair.cross_check.sentences
    assert len(pair.cross_check.copies) == 1 and min(pair.cross_check.copies[0].iou) > 0.8
    # the box: one body, no holes, sealed, in both
    box_tool = judged(sliced["box"][1]).report
    box_model = analyze_file(sliced["box"][0], resolution=box_tool.resolution).report
    assert box_model.empty.watertight is True and box_model.solid.bodies == 1
    box = compare_with_model(box_model, box_tool)
    assert box.agrees and box.layers_compared >= 95, box.sentences
    # a gap left in the toolpaths shows up against the model
    broken = tmp_path / "open.gcode"
    _remove_wall(sliced["box"][1], broken, layer=30)
    open_rep = judged(broken, model=sliced["box"][0]).report
    assert open_rep.verdict.decision == "hold" and open_rep.cross_check.agrees is False  # the G-code decides
    sentence = next(s for s in open_rep.cross_check.sentences if s.startswith("the model is watertight"))
    assert 29 <= int(re.search(r"leaks at layer (\d+)", sentence).group(1)) <= 31, sentence
    assert f"model vs G-code: {sentence}" in open_rep.verdict.warnings


@pytest.mark.corpus
def test_cross_check_with_real_corpus_models(sliced_corpus, base):
    from gatekeeper.analysis import analyze_file

    # the torus, whose first layers bridge over air (overhang perimeters only)
    t_stl, t_gcode = sliced_corpus["torus"]
    t_tool = judged(t_gcode).report
    assert t_tool.empty.watertight is True and t_tool.verdict.decision == "release", t_tool.verdict.reasons
    t_model = analyze_file(t_stl, resolution=t_tool.resolution, scale_to_height_mm=15.0).report
    torus = compare_with_model(t_model, t_tool)
    assert torus.agrees and torus.layers_compared >= 70, torus.sentences
    assert all(c.holes == 1 for li in t_tool.solid.layers for c in li.components)
    c_stl, c_gcode = sliced_corpus["cura_test"]
    c_tool = judged(c_gcode).report
    assert c_tool.empty.watertight is True and c_tool.verdict.decision == "release", c_tool.verdict.reasons
    c_model = analyze_file(c_stl, resolution=c_tool.resolution, scale_to_height_mm=c_tool.model.bounds_mm[1][2]).report
    c_cross = compare_with_model(c_model, c_tool)
    assert c_cross.agrees and c_cross.layers_compared >= 140, c_cross.sentences
    i_stl, i_gcode = sliced_corpus["idler"]
    i_tool = judged(i_gcode).report
    assert i_tool.empty.watertight is True and i_tool.solid.bodies == 1
    i_model = analyze_file(i_stl, resolution=i_tool.resolution, scale_to_height_mm=i_tool.model.bounds_mm[1][2]).report
    i_cross = compare_with_model(i_model, i_tool)
    assert i_cross.agrees and i_cross.layers_compared >= 38, i_cross.sentences
    # the corpus' own 20 mm box (CRLF ASCII STL) slices and cross-checks like the code-made one
    box_tool = judged(sliced_corpus["box"][1]).report
    box_model = analyze_file(sliced_corpus["box"][0], resolution=box_tool.resolution).report
    assert box_tool.verdict.decision == "release" and box_tool.layers == 100, box_tool.verdict.reasons
    box = compare_with_model(box_model, box_tool)
    assert box.agrees and box.layers_compared >= 95, box.sentences


def test_cura_flavoured_gcode(tmp_path, base):
    path = synth.write_gcode(synth.SliceJob(synth.ring(8, 3), height_mm=2, flavor="cura"), tmp_path / "cura.gcode")
    rep = judged(path).report
    assert rep.resolution.sources["layer_height_mm"] == "gcode (;Layer height:0.2)"
    assert rep.empty.inside_method == "toolpaths" and rep.empty.watertight is True
    assert rep.solid.bodies == 1 and all(li.components[0].holes == 1 for li in rep.solid.layers)
    assert rep.model.notes[0] == "sliced by cura"
    gap = synth.write_gcode(synth.SliceJob(synth.ring(8, 3), height_mm=2, flavor="cura", gap=(4, 108.0, 100.0)),
                            tmp_path / "cura-gap.gcode")
    rep = judged(gap).report
    assert rep.empty.watertight is False and {leak.layer for leak in rep.empty.leaks} == {4}


def _square_layers(zs: list[float], size: float = 10.0, width: float = 0.45) -> str:
    """A closed square wall with solid infill at each z (a variable-layer-height print)."""
    lines = ["; generated by PrusaSlicer 2.5.0", "G90", "M83", "G28"]
    prev = 0.0
    for z in zs:
        lines += [";LAYER_CHANGE", f";Z:{z:g}", f";HEIGHT:{z - prev:.2f}", f"G1 Z{z:g}", ";TYPE:External perimeter",
                  "G1 X100 Y100 F7800"]
        lines += [f"G1 X{x:g} Y{y:g} E0.5" for x, y in ((100 + size, 100), (100 + size, 100 + size), (100, 100 + size), (100, 100))]
        lines.append(";TYPE:Solid infill")
        y = 100.4
        while y < 100 + size - 0.3:
            lines += [f"G1 X100.3 Y{y:.3f} F7800", f"G1 X{100 + size - 0.3:.3f} Y{y:.3f} E0.4"]
            y += 0.4
        prev = z
    lines += ["M104 S0", "M140 S0", "M84", "; layer_height = 0.2", "; nozzle_diameter = 0.4",
              f"; perimeters extrusion width = {width}mm"]
    return "\n".join(lines) + "\n"


def test_variable_layer_heights_are_layers_as_printed(tmp_path, base):
    zs = [0.2, 0.3, 0.4, 0.6, 0.8, 0.9, 1.0, 1.2]
    path = tmp_path / "vlh.gcode"
    path.write_text(_square_layers(zs))
    from gatekeeper.gcode.parse import GcodeParser

    parser = GcodeParser(path)
    list(parser.blocks())
    assert parser.summary.layer_z_mm == pytest.approx(zs)
    assert parser.summary.layer_height_mm == pytest.approx([0.2, 0.1, 0.1, 0.2, 0.2, 0.1, 0.1, 0.2])
    rep = judged(path).report
    assert rep.layers == 8  # one analysis layer per printed layer, whatever its height
    assert [li.z_mm for li in rep.solid.layers] == pytest.approx([0.0] + zs[:-1])  # each layer's base, real z
    assert any(n.startswith("variable layer heights 0.1-0.2 mm") for n in rep.model.notes)
    assert rep.solid.bodies == 1 and rep.solid.islands == 0 and rep.empty.watertight is True


def test_real_support_material_reaches_the_island(tmp_path, prusa_slicer, base):
    """A post with an arm and a block hanging under the arm's end: the block starts in mid-air."""
    import trimesh

    def box(ext, centre):
        return trimesh.creation.box(extents=ext, transform=trimesh.transformations.translation_matrix(centre))

    part = trimesh.boolean.union([box([6, 6, 16], [3, 3, 8]), box([24, 6, 4], [12, 3, 14]), box([6, 6, 5], [21, 3, 9.5])],
                                 engine="manifold")
    stl = tmp_path / "gamma.stl"
    part.export(stl)
    cfg = tmp_path / "mk4.ini"
    cfg.write_text(PRUSA_CONFIG)
    reports = {}
    for name, extra in (("bare", []), ("supported", ["--support-material"])):
        gcode = tmp_path / f"{name}.gcode"
        subprocess.run([prusa_slicer, "--load", str(cfg), *extra, "--export-gcode", "--output", str(gcode), str(stl)],
                       check=True, capture_output=True, timeout=120)
        reports[name] = judged(gcode).report
    bare, sup = reports["bare"], reports["supported"]
    for rep in (bare, sup):
        assert rep.solid.bodies == 1 and rep.solid.islands == 1 and rep.empty.watertight is True
        assert rep.solid.island_nodes[0].layer == 35  # the block's underside at z 7.0
    assert bare.solid.island_nodes[0].supported is False and bare.verdict.decision == "hold"
    assert sup.solid.island_nodes[0].supported is True and sup.verdict.decision == "release"
    assert "held up by the job's support material" in sup.verdict.warnings[0]
    assert any(n.startswith("support material:") for n in sup.model.notes)


def test_sequential_printing_two_objects_one_after_the_other(tmp_path, base):
    """Two boxes printed one after the other (z climbs, then starts again at the bed)."""
    a = synth.write_gcode(synth.SliceJob(synth.box(10, 10, centre=(80, 100)), height_mm=2), tmp_path / "a.gcode")
    b = synth.write_gcode(synth.SliceJob(synth.box(10, 10, centre=(120, 100)), height_mm=2, skirt=False),
                          tmp_path / "b.gcode")
    first = a.read_text().split(";TYPE:Custom\nG1 Z")[0]  # object A without its end
    second = b.read_text()
    second = second[second.index(";LAYER_CHANGE"):]  # object B's layers, end and config
    both = tmp_path / "sequential.gcode"
    both.write_text(first + second)
    rep = judged(both).report
    assert rep.layers == 10 and rep.solid.bodies == 2 and rep.solid.islands == 0
    assert rep.empty.watertight is True and rep.verdict.decision == "release", rep.verdict.reasons
    assert max(len(li.components) for li in rep.solid.layers) == 2


def _rect_layer(x0: float, y0: float, x1: float, y1: float) -> list[str]:
    lines = [";TYPE:External perimeter", f"G1 X{x0:g} Y{y0:g} F7800"]
    lines += [f"G1 X{x:g} Y{y:g} E0.5" for x, y in ((x1, y0), (x1, y1), (x0, y1), (x0, y0))]
    lines.append(";TYPE:Solid infill")
    y = y0 + 0.4
    while y < y1 - 0.3:
        lines += [f"G1 X{x0 + 0.3:.3f} Y{y:.3f} F7800", f"G1 X{x1 - 0.3:.3f} Y{y:.3f} E0.4"]
        y += 0.4
    return lines


def test_cross_check_names_a_layer_the_slicer_split(tmp_path, base):
    """A 10 mm cube whose toolpaths split in two at one layer (a 1.5 mm slot across it)."""
    import trimesh

    stl = tmp_path / "cube.stl"
    trimesh.creation.box(extents=[10, 10, 4], transform=trimesh.transformations.translation_matrix([5, 5, 2])).export(stl)
    lines = ["; generated by PrusaSlicer 2.5.0", "G90", "M83", "G28"]
    for k in range(20):
        z = 0.2 * (k + 1)
        lines += [";LAYER_CHANGE", f";Z:{z:.1f}", f"G1 Z{z:.1f}"]
        if k == 9:
            lines += _rect_layer(100, 100, 104.25, 110) + _rect_layer(105.75, 100, 110, 110)
        else:
            lines += _rect_layer(100, 100, 110, 110)
    lines += ["M104 S0", "M84", "; layer_height = 0.2", "; nozzle_diameter = 0.4", "; perimeters extrusion width = 0.45mm"]
    gcode = tmp_path / "split.gcode"
    gcode.write_text("\n".join(lines) + "\n")
    tool = judged(gcode).report
    model = analyze_file_for(stl, tool)
    cross = compare_with_model(model, tool)
    assert not cross.agrees
    assert "layer 9: the model has one component, the toolpaths two — a gap the slicer left" in cross.sentences
    # as a pair (the model moved onto the G-code's place on the bed), the gap is named with its width
    pair = judged(gcode, model=stl).report.cross_check
    gap = [float(m.group(1)) for s in pair.sentences if (m := re.match(r"the G-code leaves a ([\d.]+) mm gap at layer 9 ", s))]
    assert gap and abs(gap[0] - (1.5 - 0.45)) <= 0.45, pair.sentences  # within one 0.45 mm cell of the slot


def analyze_file_for(stl, tool_report):
    from gatekeeper.analysis import analyze_file

    return analyze_file(stl, resolution=tool_report.resolution).report


def _prusa_printer_config(name: str) -> dict[str, str]:
    """A printer preset of the PrusaResearch bundle Debian's prusa-slicer ships, inheritance resolved."""
    bundle = Path("/usr/share/PrusaSlicer/profiles/PrusaResearch.ini")
    sections: dict[str, dict[str, str]] = {}
    current = None
    for line in bundle.read_text(encoding="utf-8").splitlines():
        head = re.match(r"^\[(.+)\]$", line)
        if head:
            current = sections.setdefault(head.group(1), {})
        elif current is not None and " = " in line and not line.startswith("#"):
            key, value = line.split(" = ", 1)
            current[key.strip()] = value

    def resolve(preset: str) -> dict[str, str]:
        section = sections[f"printer:{preset}"]
        out: dict[str, str] = {}
        for parent in filter(None, (p.strip() for p in section.get("inherits", "").split(";"))):
            out.update(resolve(parent))
        out.update({k: v for k, v in section.items() if k != "inherits"})
        return out

    keep_out = {"renamed_from", "default_print_profile", "default_filament_profile", "printer_notes", "thumbnails",
                "host_type", "printer_settings_id", "printer_variant", "printer_vendor"}
    return {k: v for k, v in resolve(name).items() if k not in keep_out}


def test_a_real_mk3s_job_with_prusas_start_gcode_passes_every_check(tmp_path, prusa_slicer):
    from gatekeeper.gcode.checks import check_gcode, hold_reasons
    from gatekeeper.profile import load_profile

    config = dict(line.split(" = ", 1) for line in PRUSA_CONFIG.splitlines())
    config.update(_prusa_printer_config("Original Prusa i3 MK3S & MK3S+"))
    for key in ("layer_height", "first_layer_height"):
        config[key] = "0.2"
    ini = tmp_path / "mk3s.ini"
    ini.write_text("".join(f"{k} = {v}\n" for k, v in config.items()))
    gcode = tmp_path / "box-mk3s.gcode"
    subprocess.run([prusa_slicer, "--load", str(ini), "--export-gcode", "--output", str(gcode),
                    str(_code_box(tmp_path / "box.stl"))], check=True, capture_output=True, timeout=120)
    text = gcode.read_text()
    assert 'M862.3 P "MK3S"' in text and "G1 Y-3 F1000 ; go outside print area" in text  # Prusa's own start
    mk3s = load_profile("prusa-mk3s")
    results = check_gcode(gcode, profile=mk3s)
    assert all(r.passed for r in results), hold_reasons(results)
    rep = judged(gcode, profile=mk3s).report
    assert rep.verdict.decision == "release", rep.verdict.reasons
    assert rep.solid.bodies == 1  # the intro line in front of the bed is not a second body
    # the same job on an MK4 is held for the printer model
    mk4 = load_profile("prusa-mk4")
    held = {r.name: r for r in check_gcode(gcode, profile=mk4)}
    assert not held["gcode.printer_model"].passed and "MK3S" in held["gcode.printer_model"].sentence


def test_a_purge_line_before_the_first_layer_is_not_part_of_the_part(tmp_path, base):
    # Cura's start G-code draws its purge line before ;LAYER:0 and before any ;TYPE:
    purge = ["G1 Z0.3 F3000", "G0 X5 Y20", "G1 X5 Y180 E15 F1500", "G1 X5.4 Y180", "G1 X5.4 Y20 E30", "G92 E0"]
    job = synth.SliceJob(synth.box(10, 10), height_mm=1, flavor="cura", extra_start=purge)
    out = judged(synth.write_gcode(job, tmp_path / "purge.gcode"))
    rep = out.report
    assert rep.solid.bodies == 1 and rep.verdict.decision == "release"
    plain = synth.SliceJob(synth.box(10, 10), height_mm=1, flavor="cura")
    ref = judged(synth.write_gcode(plain, tmp_path / "plain.gcode"))
    assert out.source.stats.aux_segments == ref.source.stats.aux_segments + 2  # the two purge strokes
    # without any marker the purge strokes stand apart on the bed: the geometric rule keeps them out
    bare = tmp_path / "bare.gcode"
    bare.write_text("\n".join(ln for ln in (tmp_path / "purge.gcode").read_text().splitlines()
                              if not ln.startswith((";LAYER", ";TYPE"))) + "\n")
    plain_rep = judged(bare)
    assert plain_rep.report.solid.bodies == 1 and plain_rep.report.verdict.decision == "release"
    assert plain_rep.source.stats.aux_segments >= 2


def test_toolpath_rasters_equal_rasterising_their_points(tmp_path):
    """ToolpathSource.layer_raster hands the pipeline what rasterising points_in would give:
    the same crop, cells, upper band and point count, layer by layer (and None for a grid
    that is not the source's own)."""
    from gatekeeper.gcode import synth
    from gatekeeper.gcode.source import ToolpathSource
    from gatekeeper.samples import write_samples
    from gatekeeper.topology.layers import LayerGrid, rasterise_layer

    jobs = [write_samples(tmp_path)["good.gcode"],
            synth.write_gcode(synth.SliceJob(synth.box(12, 9), height_mm=2.0), tmp_path / "box.gcode")]
    for path in jobs:
        src = ToolpathSource.from_gcode(path, xy_mm=0.4, layer_height_mm=0.3)
        grid = LayerGrid.covering(src.bounds_mm, 0.4, 0.3, 0.15)
        checked = 0
        for i in range(grid.n_layers + 1):  # one past the top: empty
            before = src.points_yielded
            direct = src.layer_raster(grid, i)
            counted = src.points_yielded - before
            ref = rasterise_layer(src.points_in(*grid.slab(i)), grid, i)
            np.testing.assert_array_equal(direct.filled, ref.filled)
            np.testing.assert_array_equal(direct.band_up, ref.band_up)
            assert direct.points == counted == ref.points
            if not ref.empty:
                assert (direct.row0, direct.col0) == (ref.row0, ref.col0)
                checked += 1
        assert checked >= 5  # layers with material were compared
        assert src.layer_raster(LayerGrid.covering(src.bounds_mm, 0.5, 0.3, 0.15), 1) is None
