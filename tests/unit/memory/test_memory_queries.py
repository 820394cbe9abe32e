"""Query answers for `<prefix>/memory/**`: results and exact error messages."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.memory.book import MemoryBook
from services.memory.queries import answer, to_jsonable
from services.memory.recall import MemoryConfig

ANGLES = "40,55,60,58,50"
FORCES = "3,2,2.2,1.6,1"
POSTURE = np.array([[40.0, 3.0], [55.0, 2.0], [60.0, 2.2], [58.0, 1.6], [50.0, 1.0]])


@pytest.fixture
def book(tmp_path: Path):
    with MemoryBook.open(tmp_path, MemoryConfig(cluster_on_store=False)) as book:
        cid = book.observe(POSTURE, {"object": "cube:0.05"}, now=0.0).class_id
        rep = {
            "antibodies": POSTURE[None] + 1,
            "affinity": [0.2],
            "expected_reward": [0.9],
            "trial_success": [1.0],
            "trial_damage": [float("nan")],
            "best_index": 0,
            "best_reward": 0.9,
        }
        book.store_outcome(
            cid,
            rep,
            {"q": np.zeros((3, 2), np.float32), "epsilon": 0.1},
            {"success": True},
            now=1.0,
        )
        book.observe(POSTURE + [[25.0, 2.0]] * 5, now=2.0)
        yield book


def test_classes_and_filter(book: MemoryBook) -> None:
    status, payload = answer("classes", {}, book)
    assert status == 200 and payload["n"] == 2
    assert [c["id"] for c in payload["classes"]] == ["c-000001", "c-000002"]
    book.clusters()
    status, payload = answer("/classes/", {"cluster": "1"}, book)
    assert status == 200 and [c["id"] for c in payload["classes"]] == ["c-000002"]


def test_class_with_arrays_and_json_view(book: MemoryBook) -> None:
    status, payload = answer("class/c-000001", {}, book)
    assert status == 200
    got = payload["class"]
    assert isinstance(got["antigen"], np.ndarray)
    assert got["policy"]["q"].dtype == np.float32
    text = json.dumps(to_jsonable(payload), allow_nan=False)
    back = json.loads(text)["class"]
    assert back["antigen"] == POSTURE.tolist()
    assert back["repertoire"]["trial_damage"] == [None]  # NaN becomes null


def test_match_hit_and_miss_creates_nothing(book: MemoryBook) -> None:
    status, payload = answer("match", {"angles": ANGLES, "forces": FORCES}, book)
    assert status == 200
    assert payload["hit"] and payload["class_id"] == "c-000001" and payload["ready"] is True
    assert payload["affinity"] == pytest.approx(0.0)
    far = {"angles": "0,0,0,0,0", "forces": "0,0,0,0,0", "threshold": "0.5"}
    status, payload = answer("match", far, book)
    assert status == 200 and not payload["hit"] and payload["class_id"] is None
    assert payload["nearest"] == "c-000001" and payload["threshold"] == 0.5
    assert book.stats()["n_classes"] == 2


def test_clusters_and_stats(book: MemoryBook) -> None:
    status, payload = answer("clusters", {}, book)
    assert status == 200 and payload["n_clusters"] == 2
    assert payload["labels"] == {"c-000001": 0, "c-000002": 1} and "digest" not in payload
    status, payload = answer("stats", {}, book)
    assert status == 200 and payload["n_classes"] == 2 and payload["recall_threshold"] == 1.5
    json.dumps(to_jsonable(payload), allow_nan=False)


@pytest.mark.parametrize(
    ("path", "params", "status", "message"),
    [
        (
            "classes",
            {"colour": "red"},
            400,
            "classes: unknown parameter 'colour' (accepted: cluster)",
        ),
        ("classes", {"cluster": "x"}, 400, "classes: cluster 'x' is not a number"),
        ("classes", {"cluster": "1.5"}, 400, "classes: cluster '1.5' must be an integer >= 0"),
        ("stats", {"a": "1"}, 400, "stats: unknown parameter 'a' (accepted: none)"),
        ("class/c-424242", {}, 404, "class/c-424242: unknown class id 'c-424242'"),
        ("class", {}, 404, "unknown memory selector 'class'"),
        ("nonsense/deep", {}, 404, "unknown memory selector 'nonsense/deep'; known: classes"),
        ("", {}, 404, "unknown memory selector ''"),
        ("match", {"forces": FORCES}, 400, "match: missing parameter 'angles'"),
        ("match", {"angles": ANGLES}, 400, "match: missing parameter 'forces'"),
        (
            "match",
            {"angles": "1,2,3", "forces": FORCES},
            400,
            "match: angles needs 5 comma-separated numbers (thumb..little), got 3",
        ),
        (
            "match",
            {"angles": "1,2,x,4,5", "forces": FORCES},
            400,
            "match: angles item 3 'x' is not a number",
        ),
        (
            "match",
            {"angles": "1,2,,4,5", "forces": FORCES},
            400,
            "match: angles item 3 '' is not a number",
        ),
        (
            "match",
            {"angles": "1,2,nan,4,5", "forces": FORCES},
            400,
            "match: angles item 3 'nan' is not a finite number",
        ),
        (
            "match",
            {"angles": "1,2,95,4,5", "forces": FORCES},
            400,
            "match: angles item 3 = 95 is outside 0..90 degrees",
        ),
        (
            "match",
            {"angles": ANGLES, "forces": "1,1,1,1,-0.5"},
            400,
            "match: forces item 5 = -0.5 is outside 0..20 newtons",
        ),
        (
            "match",
            {"angles": ANGLES, "forces": FORCES, "threshold": "0"},
            400,
            "match: threshold '0' must be > 0",
        ),
        (
            "match",
            {"angles": ANGLES, "forces": FORCES, "threshold": "big"},
            400,
            "match: threshold 'big' is not a number",
        ),
        (
            "match",
            {"angles": ANGLES, "forces": FORCES, "k": "1"},
            400,
            "match: unknown parameter 'k' (accepted: angles, forces, object, threshold)",
        ),
        (
            "match",
            {"angles": ANGLES, "forces": FORCES, "object": " "},
            400,
            "match: object is empty; give a spec or leave the parameter out",
        ),
        (
            "match",
            {"angles": "4_0,50,50,50,50", "forces": FORCES},
            400,
            "match: angles item 1 '4_0' is not a number",
        ),
    ],
)
def test_errors_say_what_is_wrong(
    book: MemoryBook, path: str, params: dict, status: int, message: str
) -> None:
    got_status, payload = answer(path, params, book)
    assert got_status == status
    assert payload["error"].startswith(message), payload["error"]


def test_store_failure_is_a_500_not_a_crash(book: MemoryBook) -> None:
    book.store.close()
    status, payload = answer("classes", {}, book)
    assert status == 500 and "closed" in payload["error"]


def test_a_stored_row_that_cannot_be_read_is_a_500_that_says_the_file_may_be_damaged(
    book: MemoryBook,
) -> None:
    book.store._db.execute("UPDATE outcomes SET outcome = '{\"success\": tr'")
    status, payload = answer("class/c-000001", {}, book)
    assert status == 500, payload
    assert payload["error"].startswith("a stored row cannot be read, the memory file may be")
    assert "JSONDecodeError" in payload["error"]
    assert answer("stats", {}, book)[0] == 200  # the rest still answers


def test_to_jsonable() -> None:
    value = {
        1: np.float32(2.5),
        "a": (np.arange(2), float("inf")),
        "b": {np.int64(3)},
        "c": np.array([[np.nan, 1.0]]),
    }
    assert to_jsonable(value) == {"1": 2.5, "a": [[0, 1], None], "b": [3], "c": [[None, 1.0]]}


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    path=st.sampled_from(
        ["classes", "class/c-000001", "class/x", "match", "clusters", "stats", "match/extra", "x"]
    ),
    params=st.dictionaries(
        st.sampled_from(["angles", "forces", "threshold", "cluster", "zz"]),
        st.text(alphabet="0123456789.,-eEnaif x", max_size=30),
        max_size=4,
    ),
)
def test_answer_never_raises(book: MemoryBook, path: str, params: dict) -> None:
    status, payload = answer(path, params, book)
    assert status in (200, 400, 404)
    assert (status == 200) == ("error" not in payload)
    json.dumps(to_jsonable(payload), allow_nan=False)
