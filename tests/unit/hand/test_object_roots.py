"""A hand restricted to object directories (`--objects-dir`, `coda up --secure`) opens no other
file of its host, and says nothing of whether one is there."""

from __future__ import annotations

import shutil

import pybullet_data
import pytest

from services.hand import objects
from services.hand.objects import resolve_path, restrict_object_files
from shared.objects import ObjectSpecError, parse_object_spec


@pytest.fixture
def roots(tmp_path):
    mine = tmp_path / "objects"
    mine.mkdir()
    shutil.copy(f"{pybullet_data.getDataPath()}/duck_vhacd.urdf", mine / "duck.urdf")
    outside = tmp_path / "secret.urdf"
    outside.write_text("<robot/>")
    restrict_object_files([str(mine)])
    yield mine, outside
    restrict_object_files(None)
    assert objects._ROOTS is None


def test_files_under_the_roots_and_pybullet_data_open(roots):
    mine, _ = roots
    duck = str(mine / "duck.urdf")
    assert resolve_path(parse_object_spec(f"urdf:{duck}@0.6")) == duck
    assert resolve_path(parse_object_spec("urdf:duck.urdf@0.6")) == str(mine / "duck.urdf")
    assert resolve_path(parse_object_spec("urdf:duck_vhacd.urdf@0.6")).endswith("duck_vhacd.urdf")


@pytest.mark.parametrize("where", ["outside", "missing", "dotdot"])
def test_any_other_file_is_refused_alike_whether_it_is_there_or_not(roots, where):
    mine, outside = roots
    path = {"outside": str(outside), "missing": str(outside.with_name("none.urdf")),
            "dotdot": f"{mine}/../{outside.name}"}[where]
    with pytest.raises(ObjectSpecError, match="this hand opens files only under") as err:
        resolve_path(parse_object_spec(f"urdf:{path}@1"))
    assert "not found" not in str(err.value)


def test_without_roots_any_file_is_used_as_given(tmp_path):
    restrict_object_files(None)
    outside = tmp_path / "any.urdf"
    outside.write_text("<robot/>")
    assert resolve_path(parse_object_spec(f"urdf:{outside}@1")) == str(outside)


def test_a_restricted_hand_loads_a_urdf_of_its_own_directory_by_name(roots):
    """Sized and loaded from the file found under the root, not one of the same name in
    the working directory."""
    from services.hand.objects import load_object
    from services.hand.quiet import import_pybullet_quietly

    mine, _ = roots
    (mine / "block.urdf").write_text(
        '<robot name="block"><link name="base"><inertial><mass value="0.1"/>'
        '<inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>'
        '<collision><geometry><box size="0.04 0.04 0.04"/></geometry></collision>'
        "</link></robot>"
    )
    p = import_pybullet_quietly()
    client = p.connect(p.DIRECT)
    try:
        body = load_object(parse_object_spec("urdf:block.urdf@1"), client)
        assert p.getNumBodies(physicsClientId=client) == 1 and body >= 0
    finally:
        p.disconnect(client)
