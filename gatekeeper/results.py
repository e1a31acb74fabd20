"""The user-visible results of an analysis, as pydantic models: the one vocabulary of gatekeeper.

`gatekeeper analyze --json`, the HTML report, the rules, the daemon's journal and the tests
all read these same objects. Field names are a published schema ("gatekeeper.analysis/1"):
add fields freely, never rename or remove one.

Vocabulary (docs/topology.md): a *hole* is H1 of one layer component (the paper's red
dot, its "tunnels per component"); a *cycle* is an independent loop of the Mapper graph (the
body splits and rejoins). Never call either a "tunnel" in a field name.

Units: mm, mm^2, mm^3, seconds, unless a name says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gatekeeper.record_table import RecordTable

if TYPE_CHECKING:  # annotations only: results.py imports no numeric stack
    from gatekeeper.models.model import LoadedModel
    from gatekeeper.topology.pipeline import TopologyResult

__all__ = [
    "SCHEMA_ANALYSIS",
    "Resolution",
    "ModelInfo",
    "HoleInfo",
    "ComponentInfo",
    "ComponentTable",
    "LayerInfo",
    "IslandInfo",
    "IslandTable",
    "GraphSummary",
    "Leak",
    "EmptySpace",
    "ReferenceCheck",
    "RuleResult",
    "PairedCopy",
    "CrossCheckReport",
    "Verdict",
    "Timings",
    "PlateObjectResult",
    "AnalysisReport",
    "AnalysisOutcome",
]

SCHEMA_ANALYSIS = "gatekeeper.analysis/1"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Resolution(_Model):
    """How finely the printer lays material, and where each value came from.

    `sources` maps a field name ("layer_height_mm", "xy_mm", "overlap_mm", "build_volume_mm")
    to its origin, e.g. "cli", "gcode (; layer_height = 0.2)", "printer (M115 area:)",
    "profile prusa-mk4", "default". The most specific origin wins:
    job G-code > CLI/config > printer query > profile > default (gatekeeper.profile.resolve_resolution).

    A Resolution checks itself: 0 < overlap < layer height (with no overlap no Mapper edge
    forms; with a whole layer of it every layer is its neighbour). `model_copy(update=...)`
    skips the check: build changed copies with `model_validate`.
    """

    layer_height_mm: float = Field(gt=0, allow_inf_nan=False)
    xy_mm: float = Field(gt=0, allow_inf_nan=False)
    overlap_mm: float = Field(gt=0, allow_inf_nan=False)
    build_volume_mm: list[float] | None = None  # [x, y, z] printable extent
    nozzle_diameter_mm: float | None = None  # the nozzle the job is for, when known
    filament_diameter_mm: float | None = None  # the filament (G-code header/footer > profile), when known
    profile: str | None = None  # profile name when a profile was used
    source: str = "default"  # one-line summary of the origins
    sources: dict[str, str] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _overlap_below_the_layer(self) -> "Resolution":
        if not self.overlap_mm < self.layer_height_mm:
            raise ValueError(f"overlap {self.overlap_mm:g} mm must be greater than 0 and less than the layer "
                             f"height {self.layer_height_mm:g} mm")
        return self


class ModelInfo(_Model):
    path: str
    format: str  # "stl-binary", "stl-ascii", "ply-ascii", "ply-binary", "obj", "off", "3mf", "xyz", "gcode"...
    points: int  # points the analysis rasterised (vertices, densified samples or toolpath samples)
    vertices: int | None = None  # mesh vertices after welding (None for a bare point cloud)
    faces: int | None = None  # None for a bare point cloud
    bounds_mm: list[list[float]]  # [[xmin, ymin, zmin], [xmax, ymax, zmax]] after placement on the bed
    units: str = "mm"  # units of the file as read; everything here is mm
    up: str = "z"
    densified: bool = False
    notes: list[str] = Field(default_factory=list)  # loader remarks (welded N vertices, fan-triangulated...)


class HoleInfo(_Model):
    """One hole of one layer component (with --persistence)."""

    area_mm2: float
    cells: int
    centroid_mm: list[float]  # [x, y]
    birth: float | None = None  # Ripser H1 bar, in cells, when asked
    death: float | None = None


class ComponentInfo(_Model):
    id: int  # component index within its layer; the graph node is (layer, id)
    cells: int
    bbox_mm: list[float]  # [xmin, ymin, xmax, ymax]
    holes: int
    hole_sizes: list[HoleInfo] | None = None


class ComponentTable(RecordTable):
    """A layer's components as columns; reads, validates and serialises as list[ComponentInfo]."""

    record = ComponentInfo


class LayerInfo(_Model):
    index: int
    z_mm: float  # bottom of the layer, mm above the bed
    components: ComponentTable  # list[ComponentInfo] (kept as columns: a resin job has 10^5 and more)


class IslandInfo(_Model):
    """A component above the first layer with no edge to the layer below: it starts in mid-air."""

    layer: int
    component: int
    z_mm: float
    x_mm: float
    y_mm: float
    supported: bool | None = None  # G-code jobs: support material lies below it (None = not known)


class IslandTable(RecordTable):
    """Islands as columns; reads, validates and serialises as list[IslandInfo]."""

    record = IslandInfo

    @classmethod
    def empty(cls) -> "IslandTable":
        return cls({name: None for name in IslandInfo.model_fields})


class GraphSummary(_Model):
    """A Mapper graph of layer components (the filled shell, or the printed solid)."""

    nodes: int
    edges: int
    bodies: int  # connected components of the graph
    cycles: int  # cycle rank: edges - nodes + bodies
    holes: int  # total over all nodes
    islands: int
    island_nodes: IslandTable = Field(default_factory=IslandTable.empty)  # list[IslandInfo], as columns
    max_components_per_layer: int
    layers: list[LayerInfo] = Field(default_factory=list)


class Leak(_Model):
    """Where inside air touches outside air: the wall is open here."""

    layer: int
    z_mm: float
    x_mm: float
    y_mm: float


class EmptySpace(_Model):
    regions: int  # air regions (6-connected in the layer stack), outside air included
    enclosed_regions: int  # regions that do not touch the padding
    enclosed_voids: int = 0  # enclosed regions that are not inside the model (sealed cavities: trapped resin)
    inside_method: Literal["mesh", "point-cloud", "toolpaths"] = "point-cloud"
    watertight: bool | None  # None = undetermined (a bare point cloud with no enclosed air and thin walls)
    leaks: list[Leak] = Field(default_factory=list)
    nodes: int = 0  # empty-space Mapper graph
    edges: int = 0


class ReferenceCheck(_Model):
    engine: str = "manifold3d"
    applicable: bool = True  # False for a bare point cloud
    manifold: bool | None = None
    status: str  # manifold3d's status name ("NoError", "NotManifold"...) or "not applicable"
    genus: int | None = None
    volume_mm3: float | None = None
    agrees: bool | None = None  # does the mesh verdict agree with the print verdict?
    explanation: str | None = None  # why they differ, in words


class PairedCopy(_Model):
    """One copy of the model found on the G-code's plate, and how well its footprint matches.

    The model (placed on the bed, min corner at the origin) lands on the copy by: scale about
    its bounding-box centre, a quarter turn about z, then its centre moved to (x_mm, y_mm).
    """

    x_mm: float  # where the model's bounding-box centre lands on the bed
    y_mm: float
    turn_deg: Literal[0, 90, 180, 270] = 0  # counter-clockwise about z
    scale: float = 1.0  # uniform (the G-code's height / the model's)
    iou: list[float] = Field(default_factory=list)  # per G-code layer: footprint intersection over union


class CrossCheckReport(_Model):
    """The model of a pair against its G-code (gatekeeper.crosscheck; docs/pairs.md)."""

    model_path: str
    copies: list[PairedCopy] = Field(default_factory=list)  # empty: nothing could be aligned
    extra_parts_mm: list[list[float]] = Field(default_factory=list)  # [x, y] of G-code parts no copy explains
    layers_compared: int = 0
    agrees: bool | None = None  # None: not compared (why in `status`)
    status: str = "compared"
    sentences: list[str] = Field(default_factory=list)  # each disagreement, in words a user can act on


class RuleResult(_Model):
    name: str
    severity: Literal["hold", "warn"]
    measured: str | int | float | bool | None
    expected: str
    passed: bool
    sentence: str
    origins: list[str] = Field(default_factory=list)  # "file:line" of the rule file entries merged into this rule
    check: str | None = None  # a rule file's check ("watertight"...); None for the built-in checks (gcode.*)


class Verdict(_Model):
    decision: Literal["release", "hold"]
    reasons: list[str] = Field(default_factory=list)  # why it is held (empty on release)
    warnings: list[str] = Field(default_factory=list)
    rules: list[RuleResult] = Field(default_factory=list)
    rule_files: list[str] = Field(default_factory=list)
    would_hold: list[str] = Field(default_factory=list)  # advisory mode: the reasons it was released despite


class Timings(_Model):
    load: float = 0.0
    analysis: float = 0.0
    reference: float = 0.0
    total: float = 0.0


class PlateObjectResult(_Model):
    """One labelled object of a plate, judged alone (docs/plates.md): as printed with the others cancelled."""

    index: int  # the object's number (its M486 number when the file gives one)
    name: str  # as the slicer named it ("box.stl"; "box.stl copy 1" when copies share a name)
    label: Literal["prusaslicer", "m486", "cura"]  # the labelling it was read from
    decision: Literal["release", "hold"]
    reasons: list[str] = Field(default_factory=list)
    warnings: list[str] = Field(default_factory=list)
    bounds_mm: list[list[float]]  # its printed extent on the bed, as ModelInfo.bounds_mm
    layers: int
    bodies: int
    holes: int
    islands: int
    watertight: bool | None
    leaks: list[Leak] = Field(default_factory=list)


class AnalysisReport(_Model):
    schema_: str = Field(SCHEMA_ANALYSIS, alias="schema")
    gatekeeper_version: str
    model: ModelInfo
    resolution: Resolution
    layers: int
    homology: Literal["euler", "ripser"] = "euler"
    filled: GraphSummary  # the paper's shell view: filled cells only
    solid: GraphSummary | None = None  # what a slicer fills: filled cells + enclosed air inside the model
    empty: EmptySpace
    reference: ReferenceCheck
    verdict: Verdict | None = None  # None until gatekeeper.judge decides
    timings_s: Timings
    objects: list[PlateObjectResult] = Field(default_factory=list)  # a plate's labelled objects, each judged alone
    cross_check: CrossCheckReport | None = None  # a pair's G-code report: its model against it
    paired_model: "AnalysisReport | None" = None  # a pair's G-code report: the model's own analysis and verdict

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    def to_json(self, **kwargs) -> str:
        """The published JSON form (key "schema", not "schema_")."""
        return self.model_dump_json(by_alias=True, **kwargs)

    def write_json(self, out, indent: int | None = None) -> None:
        """Write `to_json(indent=indent)` to the binary file `out`, its tables a chunk at a time
        (a resin job's JSON is hundreds of MB: record_table.write_json)."""
        from gatekeeper.record_table import write_json

        write_json(self, out, indent=indent, by_alias=True)


AnalysisReport.model_rebuild()


@dataclass
class AnalysisOutcome:
    """Everything one analysis produced, for the judge, the report writers and the daemon.

    Attributes
    ----------
    report : AnalysisReport
        The published result; its verdict is None until `gatekeeper.judge` fills it in.
    topology : TopologyResult or None
        The Mapper graphs and per-layer views. None when the analysis stopped early (`unfit`).
    model : LoadedModel
        The model placed on the bed (mm, min corner at the origin), or a G-code's toolpath preview.
    source : PointSource or None
        What the layers were rasterised from (vertices, densified mesh or toolpaths).
    checks : list of RuleResult
        The G-code safety checks run in the same pass as the toolpath analysis (empty for a model).
    unfit : list of str
        Why the analysis stopped before making any grid (too small, too large, flat): the judge
        holds the job with these sentences.
    paired : AnalysisOutcome or None
        A pair's G-code outcome: the model's own outcome (its report is ``report.paired_model``).
    """

    report: AnalysisReport
    topology: "TopologyResult | None"
    model: "LoadedModel"
    source: Any
    checks: list[RuleResult] = field(default_factory=list)
    unfit: list[str] = field(default_factory=list)
    paired: "AnalysisOutcome | None" = None
