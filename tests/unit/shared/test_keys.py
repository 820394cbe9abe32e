"""Keys are built in one place and every one of them is a valid Zenoh key expression."""

import pytest
import zenoh

from shared.keys import ANY, SERVICES, Keys, chunk, unchunk

IDS = ["glove-1", "a/b", "we*ird?$#id", "ünï", "x y", "hand.2"]


def every_key(keys: Keys, ident: str) -> list[str]:
    return [
        keys.antigen(ident, 3),
        keys.antigens(),
        keys.glove_demo(ident),
        keys.glove_demos(),
        keys.hand_cmd(ident),
        keys.hand_state(ident),
        keys.hand_trial(ident),
        keys.hand_scene(ident),
        keys.antibodies(ident),
        keys.repertoire(ident),
        keys.recall(ident),
        keys.outcome(ident),
        keys.memory("classes"),
        keys.memory("**"),
        keys.alive(ident, ident),
        keys.alive_all(),
        keys.alive_all(ident),
        keys.errors(ident),
        keys.errors_all(),
    ]


@pytest.mark.parametrize("prefix", ["coda", "test/run-1", "a.b_c"])
@pytest.mark.parametrize("ident", IDS)
def test_every_key_is_a_valid_key_expr(prefix, ident):
    for key in every_key(Keys(prefix), ident):
        assert str(zenoh.KeyExpr(key)) == key
        assert key.startswith(prefix + "/")


@pytest.mark.parametrize("ident", IDS)
def test_an_id_is_one_chunk_and_round_trips(ident):
    c = chunk(ident)
    assert "/" not in c and "*" not in c and "?" not in c and "$" not in c and "#" not in c
    assert unchunk(c) == ident


def test_wildcards_match_the_concrete_keys():
    keys = Keys("p")
    assert zenoh.KeyExpr(keys.recall(ANY)).intersects(zenoh.KeyExpr(keys.recall("g-1-0")))
    assert zenoh.KeyExpr(keys.antigens()).intersects(zenoh.KeyExpr(keys.antigen("g/x", 7)))
    assert not zenoh.KeyExpr(keys.recall(ANY)).intersects(zenoh.KeyExpr(keys.outcome("g-1-0")))
    for service in SERVICES:
        inst = keys.alive(service, "i/1")
        assert keys.alive_instance(inst) == (service, "i/1")


@pytest.mark.parametrize("prefix", ["", "a//b", "a/*", "/a", "a b", "a?"])
def test_bad_prefixes_are_refused(prefix):
    with pytest.raises(ValueError, match="prefix"):
        Keys(prefix)


def test_empty_id_is_refused():
    with pytest.raises(ValueError):
        chunk("")
