"""The mesh's own verdict, from manifold3d: is it a closed manifold, its genus and volume.

The print verdict (watertight at the printer's resolution) and the mesh verdict can differ,
both ways, and both are right about different things; `explain_disagreement` says which
way and why in a sentence for the report (docs/method.md, "Reference").
"""

from __future__ import annotations

import numpy as np

from gatekeeper.models.model import LoadedModel
from gatekeeper.results import ReferenceCheck

__all__ = ["check_reference", "explain_disagreement"]

ENGINE = "manifold3d"


def check_reference(model: LoadedModel) -> ReferenceCheck:
    """Run manifold3d on a loaded mesh.

    Parameters
    ----------
    model : LoadedModel
        vertices (v, 3) mm, faces (f, 3) or None.

    Returns
    -------
    ReferenceCheck
        status is manifold3d's status name ("NoError", "NotManifold", ...); manifold is
        True only for NoError on a non-empty mesh; genus and volume (mm^3) are set when
        manifold. A point cloud gives applicable False and status "not applicable".

    Notes
    -----
    The mesh is handed over as float32 positions and uint32 triangles (manifold3d's Mesh).
    When it is not manifold, Mesh.merge() (coincident vertices within manifold3d's own
    tolerance, which the loader's weld may have left) is tried once more, so the status
    is manifold3d's "after merge" verdict. manifold3d checks that every edge has exactly two
    oppositely oriented triangles: O(f log f); the Stanford dragon (871k triangles) takes
    about 2.5 s.
    """
    if not model.is_mesh:
        return ReferenceCheck(engine=ENGINE, applicable=False, manifold=None, status="not applicable")
    import manifold3d  # only paid for meshes

    vertices = np.ascontiguousarray(model.vertices, dtype=np.float32)
    faces = np.ascontiguousarray(model.faces, dtype=np.uint32)
    try:
        mesh = manifold3d.Mesh(vert_properties=vertices, tri_verts=faces)
        solid, status = _evaluate(manifold3d, mesh)
        # The loader's weld already merged coincident vertices; manifold3d's merge() (seams
        # within its own tolerance) costs a second pass, so it runs only when it can matter.
        if status == "NotManifold" and mesh.merge():
            solid, status = _evaluate(manifold3d, mesh)
    except Exception as exc:  # noqa: BLE001 - the reference is advisory; report, do not crash
        detail = " ".join(str(exc).split())[:120] or type(exc).__name__
        return ReferenceCheck(engine=ENGINE, manifold=False, status=f"error: {detail}")
    if solid is None or status != "NoError" or solid.is_empty():
        return ReferenceCheck(engine=ENGINE, manifold=False, status=status if status != "NoError" else "Empty")
    return ReferenceCheck(engine=ENGINE, manifold=True, status=status, genus=int(solid.genus()),
                          volume_mm3=float(solid.volume()))


# The one place that knows how manifold3d reports a mesh's status across its releases:
#   2.x: Manifold(mesh).status() is a nanobind enum with no .name; str() is "manifold3d.Error.NotManifold"
#   3.x: status() is a Python enum: .name is "NotManifold"
#   4.x: Manifold(mesh) raises ManifoldError whose .code is the enum (str() is "Not manifold")
def _evaluate(manifold3d, mesh):
    """(Manifold or None, status name such as "NoError" or "NotManifold") for a manifold3d Mesh."""
    raised = getattr(manifold3d, "ManifoldError", None)
    try:
        solid = manifold3d.Manifold(mesh)
    except Exception as exc:
        if raised is None or not isinstance(exc, raised):
            raise
        return None, _error_name(manifold3d, exc)
    return solid, _status_name(solid.status())


def _status_name(status) -> str:
    """manifold3d's Error member as its name ("NotManifold"), whichever release made it."""
    name = getattr(status, "name", None)
    return name if isinstance(name, str) else str(status).rsplit(".", 1)[-1]


def _error_name(manifold3d, exc: Exception) -> str:
    code = getattr(exc, "code", None)
    if code is not None:
        return _status_name(code)
    # no code: map the message back through the enum's own texts ("Not manifold" -> "NotManifold")
    members = getattr(manifold3d.Error, "__members__", {})
    by_text = {str(member): name for name, member in members.items()}
    text = str(exc).strip()
    return by_text.get(text, f"error: {text}")


def explain_disagreement(ref: ReferenceCheck, print_watertight: bool | None, xy_mm: float) -> str | None:
    """The sentence for the report when the mesh verdict and the print verdict differ.

    Parameters
    ----------
    ref : ReferenceCheck
        From `check_reference`.
    print_watertight : bool or None
        The analysis' verdict on the rasterised print (None: undetermined).
    xy_mm : float
        The printer's xy resolution the analysis ran at.

    Returns
    -------
    str or None
        None when they agree, or when either verdict is missing (a point cloud, an
        undetermined print, a failed reference run).

    Examples
    --------
    >>> open_mesh = ReferenceCheck(manifold=False, status="NotManifold")
    >>> explain_disagreement(open_mesh, True, 0.4).split(":")[0]
    'The mesh is not closed (manifold3d NotManifold), but the print is sealed'
    """
    if not ref.applicable or ref.manifold is None or print_watertight is None:
        return None
    if bool(ref.manifold) == bool(print_watertight):
        return None
    if print_watertight:
        return (f"The mesh is not closed (manifold3d {ref.status}), but the print is sealed: its gaps "
                f"are narrower than the printer's xy resolution ({xy_mm:g} mm), so the printed walls "
                f"close over them. Repair the mesh if it is printed finer than that.")
    genus = f", genus {ref.genus}" if ref.genus is not None else ""
    return (f"The mesh is a closed manifold (manifold3d {ref.status}{genus}), but the print leaks: at "
            f"{xy_mm:g} mm xy resolution a wall is thinner than a cell or the points are too sparse, so "
            f"the rasterised wall has gaps and inside air reaches the outside.")
