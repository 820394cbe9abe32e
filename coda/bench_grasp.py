"""`coda bench grasp`: grasp quality from one demonstration per object, against baselines run
through the same grasp trial with the same trial budget (DESIGN §6).

Per object and demonstration set (clean; noisy glove; another person's calibration):
- raw: the demonstration itself commanded on the robot hand;
- coda-no-sarsa: clonal selection, then the best antibody commanded directly;
- coda: clonal selection, SARSA trained on the fitted hand model, closed-loop execution;
- random: uniform random postures within the servo and force ranges, best one kept;
- cma-es: CMA-ES (the `cma` package) started from the demonstration.
Each method's chosen grasp is then executed over `seeds` fresh placement-jitter seeds.
Everything runs in-process on pybullet (no bus), two worker processes in parallel.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from shared.affinity import UNITS
from shared.ranges import LOWER, UPPER

OBJECTS = [
    "cube:0.05",
    "cube:0.04",
    "hexprism:0.028x0.05",
    "hexprism:0.024x0.06",
    "sphere:0.027",
    "sphere:0.032",
    "cylinder:0.025x0.06",
    "cylinder:0.02x0.07",
    "mesh:duck_vhacd.obj@0.035",
    "mesh:teddy2_VHACD_CHs.obj@0.06",
]
QUICK_OBJECTS = ["cube:0.05", "sphere:0.027"]
SETS = ("clean", "noisy", "other-person")
METHODS = ("coda", "coda-no-sarsa", "raw", "random", "cma-es")
EXEC_BASE_SEED = 10_000
JITTER_M = 0.005


def demonstration(obj: str, which: str, seed: int = 1) -> np.ndarray:
    """The antigen of one synthetic demonstration of `obj` (services.glove.teacher)."""
    from services.glove.recording import StableWindowConfig, extract_recording
    from services.glove.teacher import Person, demonstrate
    from shared.objects import parse_object_spec

    spec = parse_object_spec(obj)
    person = Person.from_seed(2 if which == "other-person" else 1)
    if which == "noisy":
        person = dataclasses.replace(
            person,
            noise_deg=person.noise_deg * 4 + 1.0,
            noise_n=person.noise_n * 4 + 0.1,
            spike_rate=person.spike_rate * 5 + 0.005,
            tremor_deg=person.tremor_deg * 2,
        )
    rec = demonstrate(spec, person, seed=seed)
    try:
        return extract_recording(rec).antigen
    except ValueError:
        lenient = StableWindowConfig(angle_threshold_deg=4.0, force_threshold_n=0.8)
        return extract_recording(rec, lenient).antigen


def _trial_fn(sim, obj: str, counter: list):
    def run(postures: np.ndarray) -> list[dict]:
        seeds = counter[0] + np.arange(len(postures))
        counter[0] += len(postures)
        return [r.to_dict() for r in sim.trials(obj, postures, seeds, JITTER_M)]

    return run


def _measured_score(result: dict, antigen: np.ndarray) -> float:
    """What a trial says of a posture: success first, then the reward of what was sensed."""
    from shared.reward import reward

    sensed = np.column_stack([result["flex_deg"], result["fsr_n"]])
    return (
        float(result["success"])
        - 2.0 * float(result["damage"])
        + 0.5 * float(reward(np.clip(sensed, LOWER, UPPER), antigen))
    )


def _execute(sim, obj: str, posture: np.ndarray, seeds: int) -> dict:
    results = [sim.trial(obj, posture, EXEC_BASE_SEED + s, JITTER_M) for s in range(seeds)]
    ok = [r.success and not r.damage for r in results]
    return {
        "executed_success": float(np.mean(ok)),
        "damage": float(np.mean([r.damage for r in results])),
    }


def _random_search(sim, obj, antigen, budget, rng) -> tuple[np.ndarray, int]:
    run = _trial_fn(sim, obj, [0])
    batch = rng.uniform(LOWER, UPPER, (budget, 5, 2))
    results = run(batch)
    scores = [_measured_score(r, antigen) for r in results]
    return batch[int(np.argmax(scores))], budget


def _cma_es(sim, obj, antigen, budget, seed) -> tuple[np.ndarray, int]:
    import cma

    run = _trial_fn(sim, obj, [0])
    lo, hi = (LOWER / UNITS).ravel(), (UPPER / UNITS).ravel()
    es = cma.CMAEvolutionStrategy(
        (antigen / UNITS).ravel(),
        1.0,
        {"seed": seed + 1, "bounds": [lo, hi], "popsize": 8, "verbose": -9, "maxfevals": budget},
    )
    best, best_score, used = antigen, -np.inf, 0
    while used < budget and not es.stop():
        xs = es.ask()[: budget - used]
        postures = np.clip(np.array(xs).reshape(-1, 5, 2) * UNITS, LOWER, UPPER)
        scores = [_measured_score(r, antigen) for r in run(postures)]
        used += len(xs)
        if len(xs) == es.popsize:
            es.tell(xs, [-s for s in scores])
        i = int(np.argmax(scores))
        if scores[i] > best_score:
            best, best_score = postures[i], scores[i]
    return best, used


def run_case(
    obj: str, which: str, seeds: int, seed: int = 0, antigen: np.ndarray | None = None
) -> list[dict]:
    from services.cloner.cloning import CloneConfig, clone
    from services.evaluator.selection import SelectionConfig, select
    from services.hand.sim import HandSim
    from services.trainer.execute import SimHand, grasp
    from services.trainer.grasp import train_on_repertoire
    from shared.reward import reward

    sim = HandSim()
    if antigen is None:  # a synthetic set; a demonstration file's antigen comes extracted
        antigen = demonstration(obj, which)
    rng = np.random.default_rng(seed)
    rows = []
    sel_cfg = SelectionConfig()
    t0 = time.perf_counter()
    rep = select(
        antigen,
        clone(antigen, CloneConfig(), rng),
        _trial_fn(sim, obj, [seed * 1_000_000]),  # another seed, other trial placements too
        sel_cfg,
        None,
        np.random.default_rng(seed),
    )
    t_sel = time.perf_counter() - t0
    budget = max(rep.trials_used, 1)
    base = {"object": obj, "set": which, "antigen_angles": antigen[:, 0].round(1).tolist()}
    if rep.best_index >= 0:
        goal = rep.antibodies[rep.best_index]
        rows.append(
            base
            | {
                "method": "coda-no-sarsa",
                "trials": rep.trials_used,
                "repertoire_success_rate": rep.success_rate,
                "select_s": t_sel,
            }
            | _execute(sim, obj, goal, seeds)
        )
        policy, _, pick, _ = train_on_repertoire(
            rep.antibodies,
            rep.trial_results,
            rep.best_index,
            rep.expected_reward,
            "sarsa",
            seed,
            task_reward=lambda p: reward(p, antigen),
        )
        hand = SimHand(sim)
        outcomes = [grasp(policy, hand, obj, EXEC_BASE_SEED + s, JITTER_M)[0] for s in range(seeds)]
        rows.append(
            base
            | {
                "method": "coda",
                "trials": rep.trials_used,
                "repertoire_success_rate": rep.success_rate,
                "goal_index": int(pick),  # the antibody trained on (best_index unless wrapped)
                "best_index": int(rep.best_index),
                "executed_success": float(
                    np.mean([o["success"] and not o["damage"] for o in outcomes])
                ),
                "damage": float(np.mean([o["damage"] for o in outcomes])),
            }
        )
    rows.append(base | {"method": "raw", "trials": 0} | _execute(sim, obj, antigen, seeds))
    best, used = _random_search(sim, obj, antigen, budget, np.random.default_rng(seed + 7))
    rows.append(base | {"method": "random", "trials": used} | _execute(sim, obj, best, seeds))
    best, used = _cma_es(sim, obj, antigen, budget, seed)
    rows.append(base | {"method": "cma-es", "trials": used} | _execute(sim, obj, best, seeds))
    sim.close()
    return rows


def _case(args):
    return run_case(*args)


def demo_cases(paths: list[str], obj: str | None = None) -> list[tuple[str, str, np.ndarray]]:
    """(object, set label, antigen) per demonstration file: its recorded object unless `obj`."""
    from services.glove.recording import extract
    from shared.objects import parse_object_spec

    cases = []
    for path in paths:
        ex = extract(path)  # RecordingError names the file and what is wrong with it
        spec = obj or ex.object
        if not spec:
            raise ValueError(f"{path}: the recording names no object; pass --object SPEC")
        cases.append((str(parse_object_spec(spec)), f"demo:{Path(path).name}", ex.antigen))
    return cases


def bench_grasp(
    seeds: int = 20,
    quick: bool = False,
    workers: int = 2,
    objects: list[str] | None = None,
    sets: list[str] | None = None,
    demos: list[str] | None = None,
    repertoires: int = 1,
) -> dict:
    """The table over objects x demonstration sets, or over demonstration files (`demos`,
    each on its recorded object, or on the one object of `objects`). With `repertoires` > 1
    each case is run from that many repertoire seeds (other clones, other trials, so another
    repertoire and policy from the same demonstration), each over all placement seeds, and
    the rates are the means over all of them."""
    from shared.objects import parse_object_spec

    if repertoires < 1:
        raise ValueError(f"--repertoires must be at least 1, got {repertoires}")

    if sets is not None:
        unknown = [s for s in sets if s not in SETS]
        if unknown:
            raise ValueError(f"unknown demonstration set(s) {unknown}; choose from {list(SETS)}")
    if demos:
        if objects and len(objects) > 1:
            raise ValueError("with demonstration files, give at most one --object")
        cases = [
            (o, label, seeds, r, antigen)
            for o, label, antigen in demo_cases(demos, objects[0] if objects else None)
            for r in range(repertoires)
        ]
    else:
        objects = [str(parse_object_spec(o)) for o in objects] if objects else None
        objects = objects or (QUICK_OBJECTS if quick else OBJECTS)
        sets = list(sets or (SETS[:2] if quick else SETS))
        cases = [(o, s, seeds, r) for o in objects for s in sets for r in range(repertoires)]
    from coda.progress import step

    t0 = time.perf_counter()
    rows = []
    with mp.get_context("spawn").Pool(min(workers, len(cases))) as pool:
        step(f"{len(cases)} cases on {min(workers, len(cases))} processes", total=len(cases) + 1)
        for case, out in zip(cases, pool.imap(_case, cases)):
            step(f"{case[0]} {case[1]}" + (f", repertoire {case[3]}" if repertoires > 1 else "")
                 + " done")
            rows.extend(out)
    return {
        "rows": _mean_over_repertoires(rows) if repertoires > 1 else rows,
        "repertoires": repertoires,
        "seeds": seeds,
        "objects": list(dict.fromkeys(c[0] for c in cases)),
        "sets": list(dict.fromkeys(c[1] for c in cases)),
        "wall_s": time.perf_counter() - t0,
        "jitter_m": JITTER_M,
    }


def _mean_over_repertoires(rows: list[dict]) -> list[dict]:
    """One row per object, set and method: the numbers averaged over the repertoire seeds."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["object"], row["set"], row["method"]), []).append(row)
    out = []
    for group in groups.values():
        row = dict(group[0])
        for k, v in row.items():
            if k.endswith("_index"):  # which antibody, per repertoire: no mean of it
                row[k] = [g[k] for g in group]
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                row[k] = float(np.mean([g[k] for g in group]))
        row["executed_success_by_repertoire"] = [g.get("executed_success") for g in group]
        out.append(row)
    return out


def grasp_markdown(data: dict) -> str:
    from coda.results import markdown_table

    table = []
    for obj in data["objects"]:
        for which in data["sets"]:
            cell = {"object": obj, "set": which}
            for r in data["rows"]:
                if r["object"] == obj and r["set"] == which:
                    cell[r["method"]] = f"{100 * r['executed_success']:.0f}%"
                    if r["method"] == "coda":
                        cell["rep"] = f"{100 * r['repertoire_success_rate']:.0f}%"
                        cell["trials"] = r["trials"]
            if len(cell) > 2:  # demonstration files: only their own object
                table.append(cell)
    cols = [
        ("object", "object"),
        ("set", "demonstration"),
        ("rep", "repertoire pass rate"),
        ("trials", "trial budget"),
    ] + [(m, m) for m in METHODS]
    by_shape = _group_table(data, _shape_of, "shape")
    by_set = _group_table(data, None, "set")
    primitives = {"rows": [r for r in data["rows"] if not r["object"].startswith("mesh:")]}
    by_set_shapes = _group_table(primitives, None, "set")
    summary = []
    for m in METHODS:
        vals = [r["executed_success"] for r in data["rows"] if r["method"] == m]
        if vals:
            summary.append(
                {
                    "method": m,
                    "mean": f"{100 * np.mean(vals):.1f}%",
                    "min": f"{100 * np.min(vals):.0f}%",
                }
            )
    return (
        f"Executed-grasp success over {data['seeds']} placement-jitter seeds "
        f"({data['jitter_m'] * 1000:.0f} mm)"
        + (
            f" from each of {data['repertoires']} repertoire seeds"
            if data.get("repertoires", 1) > 1
            else ""
        )
        + "; every baseline gets the trial budget CODA used.\n\n"
        + markdown_table(table, cols)
        + "\n\n"
        + markdown_table(
            summary,
            [("method", "method"), ("mean", "mean executed success"), ("min", "worst case")],
        )
        + (
            "\n\nPer shape (both sizes, all three demonstration sets):\n\n"
            if data["sets"] == list(SETS) and data["objects"] == OBJECTS
            else f"\n\nPer shape ({_ran(data['objects'])}; over {', '.join(data['sets'])}):\n\n"
        )
        + by_shape
        + "\n\nPer demonstration set, "
        + _ran([o for o in data["objects"] if not o.startswith("mesh:")])
        + "; `coda above baselines` compares `coda` with the best of the baselines (`tie` "
        "when equal as printed):\n\n"
        + by_set_shapes
        + "\n\nPer demonstration set, all objects (the meshes included):\n\n"
        + by_set
    )


def _ran(objects: list[str]) -> str:
    """What actually ran, for the table captions: 'the shapes cube (2 sizes), sphere'."""
    if not objects:
        return "no primitive shapes"
    shapes: dict[str, int] = {}
    for o in objects:
        shapes[_shape_of(o)] = shapes.get(_shape_of(o), 0) + 1
    return "the objects " + ", ".join(
        f"{shape} ({n} sizes)" if n > 1 else shape for shape, n in shapes.items()
    )


def _shape_of(obj: str) -> str:
    return obj if obj.startswith("mesh:") else obj.split(":")[0]


def _group_table(data: dict, key, name: str) -> str:
    """Mean executed success per method over the rows grouped by shape or demonstration set."""
    from coda.results import markdown_table

    groups: dict[str, dict[str, list[float]]] = {}
    for r in data["rows"]:
        g = key(r["object"]) if key else r["set"]
        groups.setdefault(g, {}).setdefault(r["method"], []).append(r["executed_success"])
    table = []
    for g, per in groups.items():
        means = {m: float(np.mean(v)) for m, v in per.items()}
        row = {name: g} | {m: f"{100 * v:.1f}%" for m, v in means.items()}
        baselines = [means[m] for m in METHODS[1:] if m in means]
        if "coda" in means and baselines:
            # compared as printed (0.1 %), so that a tie in the table reads as a tie
            coda, best = round(1000 * means["coda"]), round(1000 * max(baselines))
            row["above"] = "yes" if coda > best else "tie" if coda == best else "no"
        table.append(row)
    cols = [(name, name)] + [(m, m) for m in METHODS]
    if name == "set":
        cols.append(("above", "coda above baselines"))
    return markdown_table(table, cols)
