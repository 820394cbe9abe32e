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
