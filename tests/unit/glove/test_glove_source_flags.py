"""The glove source's flags are checked before it starts: a bad person seed is named."""

from __future__ import annotations

import pytest

from services.glove.service import main


def test_a_negative_person_seed_is_refused_before_anything_starts(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--person", "-1", "--teacher", "cube:0.05"])
    assert info.value.code == 2
    assert "--person must be an integer >= 0, got -1" in capsys.readouterr().err
