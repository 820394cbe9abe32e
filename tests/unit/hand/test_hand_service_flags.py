"""The hand simulator's flags are checked before it starts: a rate of 0 or nan stopped or spun
its state timer after it had joined the bus."""

from __future__ import annotations

import pytest

from services.hand import service


@pytest.mark.parametrize("argv, says", [
    (["--rate", "0"], "--rate must be a finite number > 0, got 0.0"),
    (["--rate", "nan"], "--rate must be a finite number > 0, got nan"),
    (["--settle=-1"], "--settle must be a finite number >= 0, got -1.0"),
    (["--objects-dir", __file__], f"--objects-dir {__file__}: not a directory"),
])
def test_a_bad_flag_stops_the_hand_before_it_starts(argv, says, capsys):
    with pytest.raises(SystemExit) as exc:
        service.main(argv + ["--connect", "tcp/127.0.0.1:9"])
    assert exc.value.code == 2 and says in capsys.readouterr().err
