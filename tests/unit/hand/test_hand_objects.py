"""Objects: primitives, pybullet_data meshes and URDFs load; bad files fail with their name."""

from __future__ import annotations

import pybullet as p
import pytest
from hand_cases import DUCK, FIRM, OPEN

from services.hand.objects import hexprism_mesh, load_object
from shared.objects import ObjectSpecError


def test_pybullet_data_mesh_loads_and_is_grasped(sim):
    assert not sim.trial(DUCK, OPEN, seed=0).success
    for seed in (0, 1):
        assert sim.trial(DUCK, FIRM, seed=seed).success


def test_pybullet_data_urdf_loads(sim):
    sim.place("urdf:duck_vhacd.urdf@0.6", seed=0)
    before = p.getBasePositionAndOrientation(sim.object_body, physicsClientId=sim.client)[0]
    sim.step(60)
    after = p.getBasePositionAndOrientation(sim.object_body, physicsClientId=sim.client)[0]
    assert abs(after[2] - before[2]) < 1e-3  # resting on the table, not falling through it
    _, top = sim._probe(sim.object_body)
    assert 0.02 < top < 0.08  # duck_vhacd at 0.6 is hand-sized


def test_hexprism_has_flat_faces_towards_the_fingers():
    verts, tris = hexprism_mesh(0.028, 0.05)
    assert len(verts) == 12 and len(tris) == 60
    assert max(v[0] for v in verts) == pytest.approx(0.028 * 3**0.5 / 2)


@pytest.mark.parametrize("spec", ["mesh:no_such_mesh.obj@1", "urdf:/nowhere/thing.urdf@1"])
def test_missing_file_error_names_it(sim, spec):
    name = spec.split(":", 1)[1].split("@")[0]
    with pytest.raises(ObjectSpecError, match=name):
        sim.trial(spec, FIRM)


def test_unreadable_mesh_error_names_it(sim, tmp_path):
    bad = tmp_path / "garbage.obj"
    bad.write_bytes(b"\x00\x01 this is not a mesh \xff\n")
    with pytest.raises(ObjectSpecError, match="garbage.obj"):
        sim.trial(f"mesh:{bad}@1", FIRM)


def test_a_mesh_with_a_bad_vertex_names_the_file_and_the_line(sim, tmp_path):
    bad = tmp_path / "torn.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 nan\nv 0 0 1\nf 1 2 3\n")
    with pytest.raises(ObjectSpecError, match="torn.obj.*line 3: 'v 0 1 nan' is not a vertex"):
        sim.trial(f"mesh:{bad}@1", FIRM)
    bad.write_text("# a header\nv 0 0 0\nv one 0 0\n")
    with pytest.raises(ObjectSpecError, match="torn.obj.*line 3: 'v one 0 0' is not a vertex"):
        sim.trial(f"mesh:{bad}@1", FIRM)


def test_broken_urdf_error_names_it(tmp_path):
    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot name='x'><link name=")
    client = p.connect(p.DIRECT)
    try:
        with pytest.raises(ObjectSpecError, match="broken.urdf"):
            load_object(f"urdf:{bad}@1", client)
    finally:
        p.disconnect(client)


def test_bad_spec_text_is_an_object_spec_error(sim):
    with pytest.raises(ObjectSpecError, match="blob"):
        sim.trial("blob:3", FIRM)


def test_simulator_still_works_after_a_bad_object(sim):
    with pytest.raises(ObjectSpecError):
        sim.trial("mesh:missing_again.obj@1", FIRM)
    assert sim.trial("cube:0.05", FIRM, seed=0).success


def test_a_file_object_outside_the_hands_sizes_is_refused_naming_the_scale(sim):
    with pytest.raises(ObjectSpecError, match="165 m across at scale 100.*change @SCALE"):
        sim.trial("mesh:duck_vhacd.obj@100", FIRM)
    with pytest.raises(ObjectSpecError, match="plane.urdf.*200 m across"):
        sim.trial("urdf:plane.urdf@1", FIRM)


def test_a_value_just_outside_its_range_is_shown_with_the_digits_that_say_so(tmp_path):
    from shared.objects import obj_vertex_bounds, parse_object_spec

    with pytest.raises(ObjectSpecError, match=r"break 1000\.0001 N is outside 0\.1\.\.1000 N"):
        parse_object_spec("cube:0.05,break=1000.0001")
    with pytest.raises(ObjectSpecError, match=r"size 0\.0049 m is outside 0\.005\.\.0\.5 m"):
        parse_object_spec("cube:0.0049")
    tri = tmp_path / "tri.obj"
    tri.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="3 mesh vertices; a mesh needs at least 4"):
        obj_vertex_bounds(str(tri))
    tri.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n")
    with pytest.raises(ValueError, match="4 vertices but no faces"):
        obj_vertex_bounds(str(tri))
