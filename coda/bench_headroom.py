"""`coda bench headroom`: how much any choice of antibody and grip moves could gain, at most,
over commanding the evaluator's best antibody directly (`coda-no-sarsa`).

Issue 16 asks the learnt part of CODA to beat that direct command by 5 points. At each
placement where the direct command fails, this tries every other antibody of the repertoire
(commanded directly) and every fixed sequence of rule `grip`'s moves (up to three, on the best
antibody, as the trainer's grip runs them); the placement is *reachable* if any of them holds
it (lifted, held through the shakes, not broken, no hand damage). Where the direct command
holds, the placement counts as reachable and nothing else is tried. The reachable rate is an
upper bound, chosen in hindsight placement by placement: a learner that must choose before
it sees the placement gets at most that, and usually less. The placements, repertoires and
seeds are the grasp benchmark's, so `direct` is that benchmark's `coda-no-sarsa` row.
"""

from __future__ import annotations

import itertools
from coda.workers import worker_pool
import time

import numpy as np

from coda.bench_grasp import (
    EXEC_BASE_SEED,
    JITTER_M,
    OBJECTS,
    SETS,
    SPLITS,
    case_step,
    demo_cases,
    demonstration,
    person_cases,
    repertoire_of,
)

MOVES = ("tighten", "loosen", "thumb_up", "thumb_down")
# Every sequence of one or two moves, and three tightens (grip.max_adjust is 3).
SEQUENCES = (
    [(m,) for m in MOVES]
    + [pair for pair in itertools.product(MOVES, repeat=2)]
    + [("tighten",) * 3]
)


def headroom_case(case: dict) -> dict:
    """One case and repertoire: per placement, whether the direct command held, whether
    another antibody or a move sequence did, and which one first."""
    from services.hand.sim import HandSim
    from services.trainer.config import GraspConfig
    from services.trainer.execute import SimHand
    from shared.ranges import held_cleanly
    from services.trainer.grip import (
        GRIP_ACTIONS,
        GripTable,
        episode,
        n_grip_states,
    )

    obj, seed, antigen = case["object"], case["repertoire"], case["antigen"]
    sim = HandSim()
    try:
        rep = repertoire_of(sim, obj, antigen, seed)
        row = {"object": obj, "set": case["set"], "repertoire": seed,
               "best_index": int(rep.best_index), "antibodies": len(rep.antibodies)}
        if rep.best_index < 0:  # nothing passed: the benchmark fails every placement
            none = [False] * case["seeds"]
            return row | {"direct": none, "by_antibody": none, "by_moves": none,
                          "reachable": none, "found": [None] * case["seeds"], "tried": 0}
        best = rep.antibodies[rep.best_index]
        config = GraspConfig()
        table = GripTable(np.zeros((n_grip_states(config.grip), len(GRIP_ACTIONS))), best,
                          config)
        hand = SimHand(sim)
        every = None
        if case.get("every"):  # every antibody at every placement, the best's included
            every = [[held_cleanly(sim.trial(obj, ab, EXEC_BASE_SEED + p, JITTER_M).to_dict())
                      for p in range(case["seeds"])] for ab in rep.antibodies]
        direct, by_antibody, by_moves, found, tried = [], [], [], [], 0
        for p in range(case["seeds"]):
            placement = EXEC_BASE_SEED + p
            ok = (every[rep.best_index][p] if every is not None
                  else held_cleanly(sim.trial(obj, best, placement, JITTER_M).to_dict()))
            direct.append(ok)
            hit_ab = hit_moves = None
            if not ok:
                for i, antibody in enumerate(rep.antibodies):
                    if i == rep.best_index:
                        continue
                    tried += 1
                    if (every[i][p] if every is not None else held_cleanly(
                            sim.trial(obj, antibody, placement, JITTER_M).to_dict())):
                        hit_ab = f"antibody {i}"
                        break
                for seq in SEQUENCES:
                    tried += 1
                    moves = iter(seq)
                    _, _, lifted = episode(table, hand, obj, placement, JITTER_M,
                                           lambda s, m=moves: GRIP_ACTIONS.index(next(m, "hold")))
                    if held_cleanly(lifted):
                        hit_moves = "+".join(seq)
                        break
            by_antibody.append(ok or hit_ab is not None)
            by_moves.append(ok or hit_moves is not None)
            found.append(None if ok else (hit_ab or hit_moves))
        reachable = [a or m for a, m in zip(by_antibody, by_moves)]
        return row | ({"every_antibody": every} if every is not None else {}) | {
            "direct": direct, "by_antibody": by_antibody, "by_moves": by_moves,
            "reachable": reachable, "found": found, "tried": tried}
    finally:
        sim.close()


def bench_headroom(split: str = "dev", persons: int = 1, repertoires: int = 1,
                   seeds: int = 10, workers: int = 2, objects: list[str] | None = None,
                   demos: list[str] | None = None, reading=None,
                   every_antibody: bool = False) -> dict:
    """Every case of `split` (its person demonstrations; the easy split: its ten objects in
    its three sets), or of the demonstration files `demos` (read with `reading`, each on its
    recorded object or on the one object of `objects`), from `repertoires` repertoire seeds
    over `seeds` placements.

    `every_antibody` also commands every antibody at every placement, for the best single
    antibody of each repertoire chosen in hindsight (`best_single`): the most a better pick
    by the evaluator could reach, where `by_antibody` may choose anew at each placement."""
    from coda.progress import each
    from coda.stats import interval, paired_difference

    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from {', '.join(SPLITS)}")
    if repertoires < 1 or seeds < 1 or persons < 1:
        raise ValueError(f"--repertoires, --seeds and --persons must be at least 1, got "
                         f"{repertoires}, {seeds} and {persons}")
    if demos:
        if objects and len(objects) > 1:
            raise ValueError("with demonstration files, give at most one --object")
        cases_of = demo_cases(demos, objects[0] if objects else None, reading)
    elif split == "easy":
        cases_of = [(o, s, demonstration(o, s)) for o in objects or OBJECTS for s in SETS]
    else:
        cases_of = person_cases(split, persons, objects)
    cases = [{"object": o, "set": label, "antigen": a, "repertoire": r, "seeds": seeds,
              "every": every_antibody} for o, label, a in cases_of for r in range(repertoires)]
    t0, runs = time.perf_counter(), []
    n_proc = max(1, min(workers, len(cases)))
    with worker_pool(n_proc) as pool:
        for _, row in each(cases, pool.imap(headroom_case, cases), case_step(n_proc)):
            runs.append(row)
    keys = ("direct", "by_antibody", "by_moves", "reachable")
    if every_antibody:
        keys += ("best_single",)
        for r in runs:  # a repertoire with nothing passed commanded nothing: no pick to rank
            every = r.get("every_antibody")
            r["best_single"] = _best_single(every, r["direct"]) if every else list(r["direct"])
            r["pick_rank"] = _pick_rank(every, r["best_index"]) if every else None
    n_case = len(cases_of)
    arrays = {k: np.array([r[k] for r in runs], float).reshape(n_case, repertoires, seeds)
              for k in keys}
    summary = {}
    for k in keys:
        mean, lo, hi = interval(arrays[k])
        summary[k] = {"rate": mean, "low": lo, "high": hi}
        if k != "direct":
            d, dlo, dhi = paired_difference(arrays[k], arrays["direct"])
            summary[k] |= {"minus_direct": d, "minus_direct_low": dlo, "minus_direct_high": dhi}
    return {"split": "demo" if demos else split, "persons": persons,
            "repertoires": repertoires, "seeds": seeds,
            "jitter_m": JITTER_M, "sequences": ["+".join(s) for s in SEQUENCES],
            "wall_s": time.perf_counter() - t0, "summary": summary, "runs": runs}


def _best_single(every: list, direct: list) -> list:
    """The placements of the repertoire's antibody that held most of them (the evaluator's
    best among equals, so a tie is no gain)."""
    counts = [sum(row) for row in every]
    if not counts or max(counts) <= sum(direct):
        return list(direct)
    return list(every[int(np.argmax(counts))])


def _pick_rank(every: list, best_index: int) -> int | None:
    """1 + how many antibodies of the repertoire held more placements than the evaluator's
    best; None if nothing passed its trials."""
    if best_index < 0:
        return None
    own = sum(every[best_index])
    return 1 + sum(sum(row) > own for row in every)


def headroom_markdown(data: dict) -> str:
    from coda.results import markdown_table

    s = data["summary"]

    def pct(k: str) -> str:
        return f"{100 * s[k]['rate']:.1f} % [{100 * s[k]['low']:.1f}, {100 * s[k]['high']:.1f}]"

    def gain(k: str) -> str:
        return (f"{100 * s[k]['minus_direct']:+.1f} [{100 * s[k]['minus_direct_low']:+.1f}, "
                f"{100 * s[k]['minus_direct_high']:+.1f}]")

    rows = [{"what": "the best antibody commanded directly (`coda-no-sarsa`)",
             "rate": pct("direct"), "gain": ""}]
    if "best_single" in s:
        rows.append({"what": "the repertoire's antibody that held most placements, chosen in "
                     "hindsight per repertoire", "rate": pct("best_single"),
                     "gain": gain("best_single")})
    rows += [{"what": what, "rate": pct(k), "gain": gain(k)} for k, what in (
        ("by_antibody", "or any other antibody of the repertoire"),
        ("by_moves", "or any fixed sequence of grip moves on the best"),
        ("reachable", "or either (reachable)"))]
    where = ("the demonstration files" if data["split"] == "demo"
             else f"the {data['split']} split")
    lines = [
        f"On {where}: {data['repertoires']} repertoire seed(s) per case, "
        f"{data['seeds']} placements each (the grasp benchmark's). A placement where the "
        f"direct command fails is *reachable* if another antibody of the repertoire, or one "
        f"of {len(data['sequences'])} fixed sequences of grip moves (every one or two of "
        f"{', '.join(MOVES)}; three tightens) on the best antibody, holds it. The reachable "
        f"rate is an upper bound chosen in hindsight per placement. Intervals: 95 % bootstrap "
        f"over cases, repertoires and placements; `gain` is paired against the direct "
        f"command.",
        "",
        markdown_table(rows, [("what", "placements held by"), ("rate", "rate"),
                              ("gain", "gain over direct")]),
    ]
    ranks = [r["pick_rank"] for r in data["runs"] if r.get("pick_rank") is not None]
    if ranks:
        first = sum(k == 1 for k in ranks)
        lines += ["", f"Every antibody was also commanded at every placement. The evaluator's "
                  f"best held the most placements of its repertoire (ties included) in "
                  f"{first} of {len(ranks)} repertoires; where it did not, "
                  f"{sum(k - 1 for k in ranks if k > 1)} antibodies in all held more."]
    failing = [r for r in data["runs"] if not all(r["direct"])]
    if failing:
        lines += ["", "Cases where the direct command failed somewhere:", "",
                  markdown_table([{
                      "case": f"{r['object']} {r['set']} (repertoire {r['repertoire']})",
                      "direct": f"{sum(r['direct'])}/{len(r['direct'])}",
                      "reachable": f"{sum(r['reachable'])}/{len(r['reachable'])}",
                      "found": ", ".join(f for f in r["found"] if f) or "-"}
                      for r in failing],
                      [("case", "case"), ("direct", "direct"), ("reachable", "reachable"),
                       ("found", "what held a failed placement")])]
    return "\n".join(lines)
