"""Rendezvous ownership: one owner per batch, spread over instances, stable for survivors."""

from services.evaluator.sharing import owner


def test_one_owner_spread_over_instances():
    live = ["ev-a", "ev-b", "ev-c"]
    owners = [owner(f"batch-{i}", live) for i in range(300)]
    assert set(owners) == set(live)
    assert all(owners.count(e) > 60 for e in live)
    assert owners == [owner(f"batch-{i}", list(reversed(live))) for i in range(300)]


def test_only_the_dead_owners_batches_move():
    live = ["ev-a", "ev-b", "ev-c"]
    before = {f"b{i}": owner(f"b{i}", live) for i in range(200)}
    after = {b: owner(b, ["ev-a", "ev-c"]) for b in before}
    for b, who in before.items():
        if who != "ev-b":
            assert after[b] == who
        else:
            assert after[b] in ("ev-a", "ev-c")


def test_no_live_evaluator_means_no_owner():
    assert owner("b", []) is None
