from shared.outbox import Outbox, Recent


def test_what_is_kept_is_due_until_settled_oldest_first():
    box = Outbox()
    box.keep("a1", "p/antibodies/a1", {"n": 1}, now=0.0)
    box.keep("a2", "p/antibodies/a2", {"n": 2}, now=1.0)
    assert [a for a, _, _ in box.due(now=2.0)] == ["a1", "a2"]
    assert box.settle("a1") and not box.settle("a1")
    assert box.due(now=2.0) == [("a2", "p/antibodies/a2", {"n": 2})]
    assert "a2" in box and "a1" not in box


def test_keeping_again_replaces_and_moves_to_the_back():
    box = Outbox()
    box.keep("a1", "k1", 1, now=0.0)
    box.keep("a2", "k2", 2, now=0.0)
    box.keep("a1", "k1", 3, now=1.0)
    assert box.due(now=1.0) == [("a2", "k2", 2), ("a1", "k1", 3)]


def test_old_and_surplus_messages_are_dropped():
    box = Outbox(max_age_s=10.0, max_items=3)
    for i in range(5):
        box.keep(f"a{i}", f"k{i}", i, now=float(i))
    assert [a for a, _, _ in box.due(now=5.0)] == ["a2", "a3", "a4"]
    assert [a for a, _, _ in box.due(now=13.5)] == ["a4"]
    assert len(box) == 1


def test_recent_remembers_only_the_last_ids():
    seen = Recent(size=2)
    for a in ("a1", "a2", "a3"):
        seen.add(a)
    assert "a1" not in seen and "a2" in seen and "a3" in seen
    seen.add("a2")  # touched: now the newest
    seen.add("a4")
    assert "a3" not in seen and "a2" in seen
