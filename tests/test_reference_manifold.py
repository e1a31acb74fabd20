"""check_reference against the corpus manifest's manifold3d columns; explain_disagreement's sentences."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gatekeeper.errors import ModelError
from gatekeeper.models.load import load_model
from gatekeeper.models.model import LoadedModel
from gatekeeper.reference import _status_name, check_reference, explain_disagreement
from gatekeeper.results import ReferenceCheck


def _model(mesh, faces=None):
    return LoadedModel(path="x.stl", format="stl-binary", vertices=np.asarray(mesh.vertices, float),
                       faces=np.asarray(mesh.faces if faces is None else faces))


def test_closed_box_and_torus():
    box = check_reference(_model(trimesh.creation.box(extents=[10, 20, 30])))
    assert (box.manifold, box.status, box.genus) == (True, "NoError", 0)
    assert box.volume_mm3 == pytest.approx(6000)
    torus = check_reference(_model(trimesh.creation.torus(major_radius=10, minor_radius=3)))
    assert torus.manifold and torus.genus == 1


def test_open_and_flipped_meshes_are_not_manifold():
    box = trimesh.creation.box(extents=[10, 10, 10])
    opened = check_reference(_model(box, box.faces[1:]))
    assert (opened.manifold, opened.status, opened.genus, opened.volume_mm3) == (False, "NotManifold", None, None)
    flipped = box.faces.copy()
    flipped[0] = flipped[0][::-1]
    assert check_reference(_model(box, flipped)).status == "NotManifold"


def test_status_names_read_the_same_across_manifold3d_releases():
    # manifold3d 4 raises for a bad mesh where 3 returned a status: both read as the enum's name
    box = trimesh.creation.box(extents=[10, 10, 10])
    out_of_bounds = check_reference(_model(box, box.faces + 100))
    assert (out_of_bounds.manifold, out_of_bounds.status) == (False, "VertexOutOfBounds")
    import manifold3d

    assert _status_name(manifold3d.Error.NotManifold) == "NotManifold"


def test_point_cloud_is_not_applicable():
    cloud = LoadedModel(path="p.xyz", format="xyz", vertices=np.zeros((5, 3)), faces=None)
    ref = check_reference(cloud)
    assert (ref.applicable, ref.status, ref.manifold) == (False, "not applicable", None)
    assert explain_disagreement(ref, False, 0.4) is None


@pytest.mark.corpus
def test_corpus_matches_the_manifest_after_merge(corpus_dir, corpus_manifest):
    compared = 0
    for row in corpus_manifest:
        try:
            model = load_model(corpus_dir / row["file"])
        except ModelError:
            continue
        ref = check_reference(model)
        if not model.is_mesh:
            assert ref.status == "not applicable"
            continue
        if row["file"] == "assimp-invalid__malformed.obj":
            # Deliberate: the loader drops its 3 triangles that index missing vertices, so
            # manifold3d sees an open box (NotManifold), not VertexOutOfBounds.
            assert ref.status == "NotManifold"
            continue
        # The loader welds, so compare with manifold3d's verdict after merge().
        status = row["manifold3d_status_merged"] or row["manifold3d_status"]
        assert ref.status == status, row["file"]
        assert ref.manifold == (status == "NoError")
        if ref.manifold:
            genus = row["manifold3d_genus_merged"] or row["manifold3d_genus"]
            volume = float(row["manifold3d_volume_merged"] or row["manifold3d_volume"])
            assert ref.genus == int(genus), row["file"]
            assert ref.volume_mm3 == pytest.approx(volume, rel=1e-5), row["file"]
        compared += 1
    assert compared >= 40


def test_explain_disagreement_both_ways():
    open_mesh = ReferenceCheck(manifold=False, status="NotManifold")
    sealed = explain_disagreement(open_mesh, True, 0.4)
    assert "not closed" in sealed and "0.4 mm" in sealed and "sealed" in sealed
    closed = ReferenceCheck(manifold=True, status="NoError", genus=1, volume_mm3=5.0)
    leaks = explain_disagreement(closed, False, 1.0)
    assert "closed manifold" in leaks and "genus 1" in leaks and "1 mm" in leaks and "leaks" in leaks
    assert explain_disagreement(closed, True, 0.4) is None
    assert explain_disagreement(open_mesh, False, 0.4) is None
    assert explain_disagreement(closed, None, 0.4) is None
