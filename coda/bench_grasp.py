"""`coda bench grasp`: grasp quality from one demonstration per object, against baselines run
through the same grasp trial with the same trial budget (DESIGN §6).

Splits (`--split`): `dev` and `test` are catalogue objects (shared/catalogue.toml) demonstrated
by synthetic people (services.glove.teacher) of disjoint person seeds; `dev` is the only split
any rule, threshold or hyperparameter is chosen on (docs/RESULTS.md lists each choice), `test`
is never used to choose anything; `easy` is the ten primitive and mesh objects of the first
benchmark, under the clean, noisy and other-person demonstration sets; `probe` is 16 objects
drawn from the catalogue's ranges of shape, size, mass, friction and break force, demonstrated
by person seeds of their own: on the dev side, a check on objects nobody picked.

Methods, each executed over the same `seeds` placement-jitter seeds:
- coda: clonal selection, SARSA trained on the fitted hand model, closed-loop execution;
- coda-no-sarsa: clonal selection, then the best antibody commanded directly;
- raw: the demonstration itself commanded on the robot hand;
- fixed: one posture and force limits for every object, chosen on dev (`coda bench baselines`);
- posture-only: the demonstration's flex with its forces replaced by one constant, chosen on dev;
- retarget: a per-finger linear map from glove to robot, fitted on dev;
- random: uniform random postures within the servo and force ranges, best one kept;
- cma-es: CMA-ES (the `cma` package) started from the demonstration;
- ppo (only when asked for, `pip install .[rl]`): PPO learning the object from scratch on
  `coda/HandGrasp-v0`, no demonstration, for `ppo_steps` environment steps (coda.bench_rl).
random and cma-es get the trial budget CODA used; raw, fixed, posture-only and retarget use none;
ppo uses what its step budget costs, counted as trials (lifts) and environment steps.
Everything runs in-process on pybullet (no bus), two worker processes in parallel.
"""

from __future__ import annotations

import dataclasses
import json
from coda.workers import worker_pool
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np

from shared.affinity import UNITS
from shared.ranges import LOWER, UPPER
from shared.schemas import PLACEMENT_JITTER_M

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
SPLITS = ("dev", "test", "easy", "probe", "fragile", "delicate", "heavy")
SPLIT_NAMES = {  # how the tables name each split
    "dev": "the dev split (objects and people rules are tuned on)",
    "test": "the test split (objects and people never used to choose anything)",
    "probe": "the probe split (drawn objects and people, on the dev side)",
    "fragile": "the fragile split (drawn objects that all break, on the dev side)",
    "delicate": "the delicate split (drawn light objects that break below a four-finger "
    "grip's press, on the dev side)",
    "heavy": "the heavy split (drawn objects heavier than any in the catalogue, some of them "
    "slippery, on the dev side)",
    "easy": "the easy set (the first benchmark's ten objects)",
    "demo": "the given demonstration files",
}
# Person seeds per split: disjoint, so no test demonstration comes from a person tuned on.
PERSONS = {
    "dev": (1, 2, 3, 4),
    "test": (101, 102, 103, 104),
    "probe": (201, 202, 203, 204),
    "fragile": (301, 302, 303, 304),
    "delicate": (401, 402, 403, 404),
    "heavy": (501, 502, 503, 504),
}
PROBE_SEED = 2026  # the probe split's objects: drawn once from this seed, never re-drawn
PROBE_OBJECTS = 16
FRAGILE_SEED = 2027  # the fragile split's: drawn once, never re-drawn
FRAGILE_BREAK_N = (5.0, 10.0)  # within what the fingertips press when a grip tightens
DELICATE_SEED = 2028  # the delicate split's: drawn once, never re-drawn
# Below what the thumb presses against four fingers closed at their softest (about 1 N each,
# so 4 N on the thumb), above the 1-1.5 N of a two-finger pinch: held whole only by a grasp
# that presses less than the person's does on the robot (fewer fingers, or a thumb held short).
DELICATE_BREAK_N = (2.0, 5.0)
DELICATE_MASS_KG = (0.005, 0.06)  # light enough for such a pinch to lift
HEAVY_SEED = 2029  # the heavy split's: drawn once, never re-drawn
# The catalogue's heaviest object is 0.2 kg; a user's full bottle or tin is 0.3-0.5 kg. Where
# the weight is near what the fingers' friction can carry, the demonstration's force matters.
HEAVY_MASS_KG = (0.15, 0.5)
HEAVY_FRICTION = (0.3, 0.8)
METHODS = (
    "coda",
    "coda-no-sarsa",
    "coda-table",
    "raw",
    "fixed",
    "posture-only",
    "retarget",
    "random",
    "cma-es",
)
OPTIONAL_METHODS = ("ppo",)  # run only when --methods names them
EXEC_BASE_SEED = 10_000
JITTER_M = PLACEMENT_JITTER_M
BASELINES_FILE = Path(__file__).with_name("baselines.json")


def probe_objects(n: int = PROBE_OBJECTS, seed: int = PROBE_SEED, fragile: float = 0.4,
                  break_n: tuple[float, float] = (5.0, 30.0),
                  mass_kg: tuple[float, float] = (0.01, 0.25),
                  friction_mu: tuple[float, float] = (0.25, 1.0)) -> list[str]:
    """Objects no one chose: shapes, sizes, masses, frictions and break forces drawn from the
    ranges the catalogue spans, as a user's own objects would be. They stand in, on the dev
    side, for the objects the project will be checked on, so a rule chosen on dev is also
    checked on objects it was not written for (docs/RESULTS.md, *probe split*). A share
    `fragile` of them break, at forces spread over `break_n`; masses are log-uniform over
    `mass_kg`, frictions uniform over `friction_mu`."""
    rng = np.random.default_rng(seed)

    def spread() -> np.ndarray:  # one draw in each n-th of [0, 1), shuffled (Latin hypercube)
        return rng.permutation((np.arange(n) + rng.random(n)) / n)

    width, mass, friction, crush = spread(), spread(), spread(), spread()
    out = []
    for i in range(n):
        shape = ("sphere", "cylinder", "box", "cube")[i % 4]
        lo, hi = {"sphere": (0.028, 0.072), "cylinder": (0.018, 0.07),
                  "box": (0.012, 0.055), "cube": (0.03, 0.05)}[shape]
        w = lo + (hi - lo) * width[i]
        size = {"sphere": [w / 2], "cylinder": [w / 2, rng.uniform(0.05, 0.12)],
                "box": [w, rng.uniform(0.03, 0.09), rng.uniform(0.03, 0.05)], "cube": [w]}[shape]
        spec = f"{shape}:{'x'.join(f'{v:.3f}' for v in size)}"
        m_lo, m_hi = mass_kg
        spec += f",mass={np.exp(np.log(m_lo) + np.log(m_hi / m_lo) * mass[i]):.3f}"
        f_lo, f_hi = friction_mu
        spec += f",friction={f_lo + (f_hi - f_lo) * friction[i]:.2f}"
        if crush[i] < fragile:
            lo, hi = break_n
            spec += f",break={lo + (hi - lo) * crush[i] / fragile:.1f}"
        out.append(spec)
    return out


def split_objects(split: str) -> list[str]:
    """The catalogue names of a split, in catalogue order (`easy`: the first benchmark's ten;
    `probe`: drawn objects, `probe_objects`; `fragile`: drawn objects that all break, at
    forces a tightened grip reaches, so that a crush can be studied on the dev side;
    `delicate`: drawn light objects that break below what a four-finger grip presses on the
    thumb, so only a grasp that presses less holds them whole; `heavy`: drawn objects of
    0.15-0.5 kg, where the grip's force must carry the weight)."""
    from shared.objects import catalogue_entries

    if split == "easy":
        return list(OBJECTS)
    if split == "probe":
        return probe_objects()
    if split == "fragile":
        return probe_objects(seed=FRAGILE_SEED, fragile=1.0, break_n=FRAGILE_BREAK_N)
    if split == "delicate":
        return probe_objects(seed=DELICATE_SEED, fragile=1.0, break_n=DELICATE_BREAK_N,
                             mass_kg=DELICATE_MASS_KG)
    if split == "heavy":
        return probe_objects(seed=HEAVY_SEED, fragile=0.0, mass_kg=HEAVY_MASS_KG,
                             friction_mu=HEAVY_FRICTION)
    if split not in PERSONS:
        raise ValueError(f"unknown split {split!r}; choose from {', '.join(SPLITS)}")
    return [name for name, (_, entry) in catalogue_entries().items() if entry["split"] == split]


def split_cases(split: str, persons: int = 1) -> list[tuple[str, int]]:
    """(object, person seed) pairs: each object with `persons` people of the split, taken in
    turn from its person seeds so that every person demonstrates some objects."""
    objects, seeds = split_objects(split), PERSONS[split]
    if not 1 <= persons <= len(seeds):
        raise ValueError(f"--persons must be 1..{len(seeds)}, got {persons}")
    return [
        (obj, seeds[(i + k) % len(seeds)]) for i, obj in enumerate(objects) for k in range(persons)
    ]


def person_demonstration(obj: str, person_seed: int, seed: int = 1) -> np.ndarray:
    """The antigen of one demonstration of `obj` by the teacher's person `person_seed`."""
    from services.glove.teacher import Person

    return _antigen_of(obj, Person.from_seed(person_seed), seed)


def _antigen_of(obj: str, person, seed: int) -> np.ndarray:
    from services.glove.recording import extract_recording
    from services.glove.teacher import demonstrate
    from shared.objects import parse_object_spec

    rec = demonstrate(parse_object_spec(obj), person, seed=seed)
    return extract_recording(rec).antigen


def demonstration(obj: str, which: str, seed: int = 1) -> np.ndarray:
    """The antigen of one synthetic demonstration of `obj` in an easy-split set."""
    from services.glove.teacher import Person

    person = Person.from_seed(2 if which == "other-person" else 1)
    if which == "noisy":
        person = dataclasses.replace(
            person,
            noise_deg=person.noise_deg * 4 + 1.0,
            noise_n=person.noise_n * 4 + 0.1,
            spike_rate=person.spike_rate * 5 + 0.005,
            tremor_deg=person.tremor_deg * 2,
        )
    return _antigen_of(obj, person, seed)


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
        - 1.0 * float(result.get("broken", False))
        + 0.5 * float(reward(np.clip(sensed, LOWER, UPPER), antigen))
    )


def _execute(sim, obj: str, posture: np.ndarray, seeds: int) -> dict:
    results = [sim.trial(obj, posture, EXEC_BASE_SEED + s, JITTER_M) for s in range(seeds)]
    return _outcomes(
        [r.success for r in results],
        [r.broken for r in results],
        [r.damage for r in results],
        [r.failure for r in results],
    )


def _grip_seeds(repertoire: int, episodes: int) -> np.ndarray:
    """Placements of rule `grip`'s episodes: neither the evaluator's (repertoire x 1e6 up)
    nor the executions' (EXEC_BASE_SEED up)."""
    return repertoire * 1_000_000 + 900_000 + np.arange(episodes)


def _grasp_with(policy, sim, obj: str, seeds: int) -> dict:
    """The trainer's closed loop (services.trainer.execute.grasp) over the placements.

    `broken` is the grasp's own, as the trial judges it at the end of the lift and shakes
    (what `_execute` reads for the direct command): the hand opens after that, and an object
    it lets fall can press a finger past its break force then, which is no part of the grasp
    (the simulator's `broken` keeps counting until the next placement)."""
    from services.trainer.execute import SimHand, grasp

    hand = SimHand(sim)
    ok, broken, damage, failures = [], [], [], []
    for s in range(seeds):
        outcome = grasp(policy, hand, obj, EXEC_BASE_SEED + s, JITTER_M)[0]
        broken.append(bool(outcome.get("broken", False)))
        damage.append(bool(outcome["damage"]))
        ok.append(bool(outcome["success"]) and not damage[-1] and not broken[-1])
        why = outcome.get("failure") or ("broken" if broken[-1] else "hand damage")
        failures.append("" if ok[-1] else why)
    return _outcomes(ok, broken, damage, failures)


NO_GRASP = "no antibody passed the evaluator's trials"  # a CODA row with nothing to command


def _outcomes(ok: list, broken: list, damage: list, failures: list | None = None) -> dict:
    """A row's rates and its placements' outcomes; `failures` (why each failed placement
    failed, shared.ranges.FAILURES) counted by reason, where the trial says it."""
    out = {
        "executed_success": float(np.mean(ok)),
        "broken": float(np.mean(broken)),
        "damage": float(np.mean(damage)),
        "outcomes": [bool(v) for v in ok],
    }
    if failures is not None:
        out["failures"] = dict(Counter(f for f in failures if f))
    return out


def load_baselines(path: Path | None = None) -> dict:
    """The dev-fitted baselines (`coda bench baselines` writes them)."""
    path = path or BASELINES_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(
            f"{path} is missing: run `coda bench baselines` (it fits them on dev)"
        ) from None


def fixed_posture(baselines: dict) -> np.ndarray:
    return np.asarray(baselines["fixed"]["posture"], float)


def posture_only(antigen: np.ndarray, baselines: dict) -> np.ndarray:
    """The demonstration's flex, every force limit the dev-chosen constant."""
    out = np.array(antigen, float)
    out[:, 1] = baselines["posture-only"]["force_n"]
    return out


def retarget(antigen: np.ndarray, baselines: dict) -> np.ndarray:
    """robot = gain * glove + offset, per finger and per column, as fitted on dev."""
    fit = baselines["retarget"]
    out = np.asarray(fit["gain"], float) * antigen + np.asarray(fit["offset"], float)
    return np.clip(out, LOWER, UPPER)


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


def repertoire_of(sim, obj: str, antigen: np.ndarray, seed: int, selection=None, reward=None):
    """The repertoire the cloner and the evaluator grow from `antigen` with repertoire seed
    `seed`, its trials at placements of that seed's own (seed x 1e6 up); `selection` and
    `reward`: the evaluator's SelectionConfig and RewardConfig, None for their defaults."""
    from services.cloner.cloning import CloneConfig, clone
    from services.evaluator.selection import SelectionConfig, select

    return select(
        antigen,
        clone(antigen, CloneConfig(), np.random.default_rng(seed)),
        _trial_fn(sim, obj, [seed * 1_000_000]),
        selection or SelectionConfig(),
        reward,
        np.random.default_rng(seed),
    )


def person_cases(split: str, persons: int = 1, objects: list[str] | None = None) -> list:
    """(object, label, antigen) of a split's person demonstrations (not the easy set's),
    on `objects` instead of the split's own when given."""
    from shared.objects import parse_object_spec

    pairs = split_cases(split, persons)
    if objects:
        names = [str(parse_object_spec(o)) for o in objects]
        pairs = [(o, p) for o in names for p in PERSONS[split][:persons]]
    return [(o, f"p{p}", person_demonstration(o, p)) for o, p in pairs]


def run_case(case: dict) -> list[dict]:
    """Every method on one case (object, demonstration, repertoire seed): one row per method,
    each with its per-placement `outcomes`."""
    from services.hand.sim import HandSim
    from services.trainer.execute import SimHand
    from services.trainer.grip import episodes_needed, hand_written_grip, learn_grip
    from services.trainer.training import (
        goal_from_repertoire,
        hand_written_policy,
        train_on_repertoire,
    )
    from shared.reward import reward

    obj, seeds, seed = case["object"], case["seeds"], case["repertoire"]
    methods, antigen, baselines = case["methods"], case["antigen"], case.get("baselines")
    from services.trainer.config import GraspConfig, ablate

    grasp_cfg = ablate(case.get("grasp_config") or GraspConfig(), case.get("ablate") or [])
    grasp_cfg = ablate(grasp_cfg, case.get("enable") or [], enabled=True)
    sim = HandSim()
    rows = []
    base = {
        "object": obj,
        "set": case["set"],
        "repertoire": seed,
        "antigen_angles": antigen[:, 0].round(1).tolist(),
        "antigen_forces": antigen[:, 1].round(2).tolist(),
    }
    t0 = time.perf_counter()
    reward_cfg = case.get("reward_config")  # CODA's task reward (the baselines keep theirs)
    rep = repertoire_of(sim, obj, antigen, seed, case.get("selection_config"), reward_cfg)
    t_sel = time.perf_counter() - t0
    learns_grip = grasp_cfg.grip.enabled and rep.best_index >= 0
    episodes = 0
    if learns_grip:  # the antibody the trainer will choose, and how many episodes it needs
        _, chosen, _ = goal_from_repertoire(rep.antibodies, rep.trial_results, rep.best_index,
                                            rep.expected_reward, seed, grasp_cfg)
        episodes = episodes_needed(rep.trial_results[chosen], grasp_cfg.grip)
    budget = max(rep.trials_used + episodes, 1)  # rule `grip`: its episodes are trials too
    coda = {"trials": rep.trials_used, "repertoire_success_rate": rep.success_rate}
    if rep.best_index >= 0 and "coda-no-sarsa" in methods:
        goal = rep.antibodies[rep.best_index]
        rows.append(
            base | {"method": "coda-no-sarsa", "select_s": t_sel} | coda
            | _execute(sim, obj, goal, seeds)
        )
    if rep.best_index >= 0 and "coda" in methods:
        policy, _, pick, _ = train_on_repertoire(
            rep.antibodies,
            rep.trial_results,
            rep.best_index,
            rep.expected_reward,
            case.get("algorithm", "sarsa"),
            seed,
            task_reward=lambda p: reward(p, antigen, reward_cfg),
            config=grasp_cfg,
        )
        learnt = {}
        if learns_grip:
            policy.grip, glog, compared = learn_grip(
                pick, rep.antibodies, rep.trial_results, SimHand(sim), obj,
                _grip_seeds(seed, episodes), JITTER_M, policy.config,
                case.get("algorithm", "sarsa"), seed,
            )
            pick = compared.kept
            learnt = {"trials": rep.trials_used + episodes, "grip_episodes_held": glog.held,
                      "compare_episodes": compared.episodes}
        rows.append(
            base
            | {"method": "coda", "goal_index": int(pick), "best_index": int(rep.best_index)}
            | coda
            | learnt
            | _grasp_with(policy, sim, obj, seeds)
        )
    if rep.best_index >= 0 and "coda-table" in methods:  # the same goal, a hand-written table
        goal, pick, model = goal_from_repertoire(
            rep.antibodies, rep.trial_results, rep.best_index, rep.expected_reward, seed,
            grasp_cfg,
        )
        table = hand_written_policy(goal, model, grasp_cfg, rep.antibodies[pick])
        if learns_grip:
            table.grip = hand_written_grip(rep.antibodies[pick], table.config)
        rows.append(
            base
            | {"method": "coda-table", "goal_index": int(pick)}
            | coda
            | _grasp_with(table, sim, obj, seeds)
        )
    for method in ("coda", "coda-no-sarsa", "coda-table"):  # no passing antibody: failed here
        if method in methods and rep.best_index < 0:
            none = [False] * seeds
            rows.append(
                base
                | {"method": method}
                | coda
                | _outcomes(none, none, none, [NO_GRASP] * seeds)
            )
    fixed = {"raw": lambda: antigen}
    if baselines is not None:
        fixed |= {
            "fixed": lambda: fixed_posture(baselines),
            "posture-only": lambda: posture_only(antigen, baselines),
            "retarget": lambda: retarget(antigen, baselines),
        }
    for method, posture in fixed.items():
        if method in methods:
            executed = _execute(sim, obj, posture(), seeds)
            rows.append(base | {"method": method, "trials": 0} | executed)
    if "random" in methods:
        best, used = _random_search(sim, obj, antigen, budget, np.random.default_rng(seed + 7))
        rows.append(base | {"method": "random", "trials": used} | _execute(sim, obj, best, seeds))
    if "cma-es" in methods:
        best, used = _cma_es(sim, obj, antigen, budget, seed)
        rows.append(base | {"method": "cma-es", "trials": used} | _execute(sim, obj, best, seeds))
    sim.close()
    return rows


def case_step(processes: int):
    return lambda case: (
        f"{case['object']} {case['set']}, repertoire {case['repertoire']} "
        f"({processes} process{'es' if processes > 1 else ''})"
    )


def demo_cases(
    paths: list[str], obj: str | None = None, reading=None
) -> list[tuple[str, str, np.ndarray]]:
    """(object, set label, antigen) per demonstration file: its recorded object unless `obj`;
    read with `reading` (services.glove.options.ReadOptions: the --glove, --mapping and hold
    flags), else the defaults."""
    from services.glove.options import ReadOptions
    from shared.objects import parse_object_spec

    reading = reading or ReadOptions()
    real = [os.path.realpath(p) for p in paths]  # x.csv and ./x.csv are one file
    twice = [p for p, r in zip(paths, real) if real.count(r) > 1]
    if twice:
        raise ValueError(f"--demo {twice[0]} is given twice")
    names = [Path(p).name for p in paths]
    cases = []
    for path, name in zip(paths, names):
        # RecordingError names the file and what is wrong with it; `obj` replaces the object
        # the file names, which is then not read at all (as `coda glove extract --object`)
        ex = reading.extract(path, object=obj)
        spec = ex.object
        if not spec:
            raise ValueError(f"{path}: the recording names no object; pass --object SPEC")
        # the file's name labels its rows; two files of one name (a/take.csv, b/take.csv)
        # are told apart by their paths, never pooled into one case
        label = f"demo:{path if names.count(name) > 1 else name}"
        cases.append((str(parse_object_spec(spec)), label, ex.antigen))
    return cases


def rule_groups(names) -> tuple[list[str], list[str]]:
    """`names` (--ablate or --enable: a list, `-` read as `_`) as (the trainer's rule groups,
    the evaluator's); ValueError names one that is neither and lists both kinds."""
    from services.evaluator.selection import SELECTION_RULES
    from services.trainer.config import RULE_GROUPS

    trainer, evaluator = [], []
    for raw in names or []:
        name = raw.strip().replace("-", "_")
        if name in RULE_GROUPS:
            trainer.append(name)
        elif name in SELECTION_RULES:
            evaluator.append(name)
        else:
            raise ValueError(
                f"unknown rule group {raw!r}; the trainer's: {', '.join(RULE_GROUPS)}; the "
                f"evaluator's: {', '.join(SELECTION_RULES)}"
            )
    return trainer, evaluator


def bench_grasp(
    seeds: int = 10,
    quick: bool = False,
    workers: int = 2,
    objects: list[str] | None = None,
    sets: list[str] | None = None,
    demos: list[str] | None = None,
    repertoires: int = 3,
    split: str = "easy",
    persons: int = 1,
    methods: list[str] | None = None,
    reading=None,
    ablate: list[str] | None = None,
    ppo_steps=None,
    enable: list[str] | None = None,
    algorithm: str = "sarsa",
    grasp_config=None,
    selection_config=None,
    reward_config=None,
    settings: dict[str, str] | None = None,
) -> dict:
    """The table over a split's cases (or over demonstration files, `demos`, each on its
    recorded object or on the one object of `objects`), each case run from `repertoires`
    repertoire seeds, each executed over `seeds` placements; summary rates with bootstrap
    intervals and paired CODA-minus-baseline intervals. `grasp_config`, `selection_config` and
    `reward_config`: CODA's trainer, evaluator and task reward (defaults when None); `settings`: the
    flags that gave them, as the tables name them ({"--selection.trial_budget": "12"})."""
    from shared.objects import parse_object_spec

    if repertoires < 1:
        raise ValueError(f"--repertoires must be at least 1, got {repertoires}")
    if seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {seeds}")
    if persons < 1:
        raise ValueError(f"--persons must be at least 1, got {persons}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from {', '.join(SPLITS)}")
    from services.trainer.td import ALGORITHMS

    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; choose from {', '.join(ALGORITHMS)}")
    methods = list(METHODS) if methods is None else [str(m).strip() for m in methods]
    if not methods or not all(methods):
        raise ValueError(f"--methods: an empty method name; choose from "
                         f"{', '.join(METHODS + OPTIONAL_METHODS)} (leave it out for all)")
    twice = sorted({m for m in methods if methods.count(m) > 1})
    if twice:
        raise ValueError(f"--methods names {', '.join(twice)} more than once")
    unknown = [m for m in methods if m not in METHODS + OPTIONAL_METHODS]
    if unknown:
        raise ValueError(
            f"unknown method(s) {unknown}; choose from {', '.join(METHODS + OPTIONAL_METHODS)}"
        )
    if "ppo" in methods:
        from coda.bench_rl import PPO_STEPS, ppo_checkpoints, require_rl

        require_rl()  # the missing extra, named before any trial
        ppo_steps = ppo_checkpoints(ppo_steps or PPO_STEPS)
    if sets is not None:
        unknown = [s for s in sets if s not in SETS]
        if unknown:
            raise ValueError(f"unknown demonstration set(s) {unknown}; choose from {list(SETS)}")
    trainer_off, evaluator_off = rule_groups(ablate)
    trainer_on, evaluator_on = rule_groups(enable)
    both = sorted(set(trainer_off + evaluator_off) & set(trainer_on + evaluator_on))
    if both:
        raise ValueError(f"rule group(s) {', '.join(both)} given to both --ablate and --enable")
    if evaluator_off or evaluator_on:
        from services.evaluator.selection import SelectionConfig, switch_rules

        selection_config = switch_rules(selection_config or SelectionConfig(), evaluator_off)
        selection_config = switch_rules(selection_config, evaluator_on, enabled=True)
    needs_fit = {"fixed", "posture-only", "retarget"} & set(methods)
    baselines = load_baselines() if needs_fit else None
    demos_of: list[tuple[str, str, np.ndarray]] = []
    if demos:
        if objects and len(objects) > 1:
            raise ValueError("with demonstration files, give at most one --object")
        demos_of = demo_cases(demos, objects[0] if objects else None, reading)
    elif split == "easy":
        objects = [str(parse_object_spec(o)) for o in objects] if objects else None
        objects = objects or (QUICK_OBJECTS if quick else OBJECTS)
        chosen = list(sets or (SETS[:2] if quick else SETS))
        demos_of = [(o, s, demonstration(o, s)) for o in objects for s in chosen]
    else:
        demos_of = person_cases(split, persons, objects)
    in_case = [m for m in methods if m not in OPTIONAL_METHODS]
    cases = [
        {"object": o, "set": label, "antigen": antigen, "seeds": seeds, "repertoire": r,
         "methods": in_case, "baselines": baselines, "ablate": trainer_off,
         "enable": trainer_on, "algorithm": algorithm, "grasp_config": grasp_config,
         "selection_config": selection_config, "reward_config": reward_config}
        for o, label, antigen in demos_of
        for r in range(repertoires)
    ]
    from coda.progress import each

    t0 = time.perf_counter()
    rows = []
    n_proc = max(1, min(workers, len(cases)))
    if in_case:
        with worker_pool(n_proc) as pool:
            for _, out in each(cases, pool.imap(run_case, cases), case_step(n_proc)):
                rows.extend(out)
    if "ppo" in methods:
        rows.extend(_ppo_rows(cases, seeds, repertoires, ppo_steps, workers))
    data = {
        "split": "demo" if demos else split,
        "repertoires": repertoires,
        "seeds": seeds,
        "methods": methods,
        "ablate": list(ablate or []),
        "enable": list(enable or []),
        "algorithm": algorithm,
        "settings": dict(settings or {}),
        "objects": list(dict.fromkeys(c["object"] for c in cases)),
        "sets": list(dict.fromkeys(c["set"] for c in cases)),
        "wall_s": time.perf_counter() - t0,
        "jitter_m": JITTER_M,
    }
    if "ppo" in methods:
        from coda.bench_rl import curve_summary

        data["ppo_steps"] = ppo_steps
        data["ppo_curve"] = curve_summary([r for r in rows if r["method"] == "ppo"])
    data["summary"] = summarise(rows, methods)
    data["rows"] = _mean_over_repertoires(rows)
    data["runs"] = rows
    return data


def _ppo_rows(cases: list[dict], seeds: int, repertoires: int, steps, workers: int) -> list[dict]:
    """One PPO training per object and repertoire seed, its row repeated for every case of that
    object (PPO sees no demonstration), executed under the cases' own placements."""
    from coda.bench_rl import ppo_rows

    objects = list(dict.fromkeys(c["object"] for c in cases))
    placements = [EXEC_BASE_SEED + s for s in range(seeds)]
    trained = ppo_rows(objects, repertoires, placements, steps, workers)
    rows = []
    for case in cases:
        got = trained[(case["object"], case["repertoire"])]
        last = got["curve"][-1]
        rows.append(
            {
                "object": case["object"],
                "set": case["set"],
                "repertoire": case["repertoire"],
                "method": "ppo",
                "trials": last["trials"],
                "env_steps": last["env_steps"],
                "curve": got["curve"],
            }
            | _outcomes(last["ok"], last["broken"], last["damage"], last.get("failure"))
        )
    return rows


def outcome_array(rows: list[dict], method: str) -> np.ndarray:
    """(cases, repertoires, placements) 0/1 of one method, cases in first-seen order."""
    by_case: dict[tuple, dict[int, list]] = {}
    for r in rows:
        if r["method"] == method:
            by_case.setdefault((r["object"], r["set"]), {})[r["repertoire"]] = r["outcomes"]
    return np.array([[reps[k] for k in sorted(reps)] for reps in by_case.values()], float)


def summarise(rows: list[dict], methods: list[str]) -> list[dict]:
    """Per method: executed success with its 95 % interval, broken and damage fractions, the
    trials used, and the paired CODA-minus-method interval."""
    from coda.stats import interval, paired_difference

    out = []
    coda = outcome_array(rows, "coda") if "coda" in methods else None
    for m in methods:
        arr = outcome_array(rows, m)
        if arr.size == 0:
            continue
        mean, lo, hi = interval(arr)
        mine = [r for r in rows if r["method"] == m]
        row = {
            "method": m,
            "executed_success": mean,
            "low": lo,
            "high": hi,
            "broken": float(np.mean([r["broken"] for r in mine])),
            "damage": float(np.mean([r["damage"] for r in mine])),
            "trials": float(np.mean([r.get("trials", 0) for r in mine])),
            "worst_case": float(np.min(arr.mean(axis=(1, 2)))),
        }
        if "repertoire_success_rate" in mine[0]:
            row["repertoire_success_rate"] = float(
                np.mean([r["repertoire_success_rate"] for r in mine])
            )
        failures = _failure_counts(mine)
        if failures is not None:
            row["failures"], row["placements"] = failures, int(arr.size)
        if coda is not None and m != "coda" and arr.shape == coda.shape:
            d, dlo, dhi = paired_difference(coda, arr)
            row |= {"coda_minus": d, "coda_minus_low": dlo, "coda_minus_high": dhi}
        out.append(row)
    return out


def _failure_counts(rows: list[dict]) -> dict | None:
    """The rows' failure reasons counted together; None when no row recorded them (a run
    made before they were, or PPO's rows)."""
    if not any("failures" in r for r in rows):
        return None
    return dict(sum((Counter(r.get("failures", {})) for r in rows), Counter()))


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
        failures = _failure_counts(group)  # over every repertoire, not the first's
        if failures is not None:
            row["failures"] = failures
        row["executed_success_by_repertoire"] = [g.get("executed_success") for g in group]
        row["outcomes"] = [g["outcomes"] for g in group]
        row.pop("repertoire", None)
        out.append(row)
    return out


def grasp_markdown(data: dict) -> str:
    from coda.results import markdown_table

    methods = data["methods"]
    table = []
    for obj in data["objects"]:
        for which in data["sets"]:
            cell = {"object": obj, "set": which}
            for r in data["rows"]:
                if r["object"] == obj and r["set"] == which:
                    cell[r["method"]] = f"{100 * r['executed_success']:.0f}%" + (
                        f" ({100 * r['broken']:.0f}% broken)" if r["broken"] > 0 else ""
                    )
                    if r["method"] == "coda":
                        cell["rep"] = f"{100 * r['repertoire_success_rate']:.0f}%"
                        cell["trials"] = f"{r['trials']:.0f}"
            if len(cell) > 2:
                table.append(cell)
    cols = [
        ("object", "object"),
        ("set", "demonstration"),
        ("rep", "repertoire pass rate"),
        ("trials", "trial budget"),
    ] + [(m, m) for m in methods]
    summary = []
    for s in data["summary"]:
        row = {
            "method": s["method"],
            "rate": f"{100 * s['executed_success']:.1f}% "
            f"[{100 * s['low']:.1f}, {100 * s['high']:.1f}]",
            "broken": f"{100 * s['broken']:.1f}%",
            "damage": f"{100 * s['damage']:.1f}%",
            "worst": f"{100 * s['worst_case']:.0f}%",
            "trials": f"{s['trials']:.0f}",
        }
        if "coda_minus" in s:
            row["paired"] = (
                f"{100 * s['coda_minus']:+.1f} [{100 * s['coda_minus_low']:+.1f}, "
                f"{100 * s['coda_minus_high']:+.1f}]"
            )
        if "repertoire_success_rate" in s:
            row["rep"] = f"{100 * s['repertoire_success_rate']:.1f}%"
        summary.append(row)
    where = SPLIT_NAMES[data["split"]]
    return (
        f"On {where}: {len(data['objects'])} objects, {len(data['sets'])} demonstration "
        f"label(s), {data['repertoires']} repertoire seeds per case, {data['seeds']} "
        f"placement-jitter seeds ({data['jitter_m'] * 1000:.0f} mm, yaw +-15 deg) per repertoire; "
        "random and cma-es get the trial budget CODA used. Success: lifted, held through the "
        "1 s hold and the sideways and vertical shakes, not broken, no hand damage. Intervals "
        "are 95 % bootstrap intervals over cases, repertoires and placements; `coda minus` is "
        "the paired difference."
        + (
            f" CODA's methods ran with the rule group(s) {', '.join(data['ablate'])} switched off."
            if data.get("ablate")
            else ""
        )
        + (
            f" CODA's methods ran with the rule group(s) {', '.join(data['enable'])} switched on."
            if data.get("enable")
            else ""
        )
        + (
            f" CODA's tables learnt by {data['algorithm']}."
            if data.get("algorithm", "sarsa") != "sarsa"
            else ""
        )
        + (
            " CODA's settings for the run: "
            + ", ".join(f"`{flag} {value}`" for flag, value in data["settings"].items())
            + " (every other setting its default)."
            if data.get("settings")
            else ""
        )
        + "\n\n"
        + markdown_table(
            summary,
            [
                ("method", "method"),
                ("rate", "executed success [95 % CI]"),
                ("paired", "coda minus method [95 % CI]"),
                ("broken", "broken"),
                ("damage", "hand damage"),
                ("worst", "worst case"),
                ("trials", "trials"),
                ("rep", "repertoire pass rate"),
            ],
        )
        + _failures_markdown(data)
        + _ppo_markdown(data)
        + "\n\nPer case (executed success over all repertoires and placements):\n\n"
        + markdown_table(table, cols)
    )


def _failures_markdown(data: dict) -> str:
    """Why the failed placements failed, per method (shared.ranges.FAILURES, first that
    applies), as a share of all its placements; '' for a run that did not record it."""
    from coda.results import markdown_table
    from shared.ranges import FAILURES

    with_reasons = [s for s in data["summary"] if s.get("failures")]
    if not with_reasons:
        return ""
    seen = {why for s in with_reasons for why in s["failures"]}
    reasons = [w for w in (*FAILURES, NO_GRASP) if w in seen] + sorted(
        seen - {*FAILURES, NO_GRASP}
    )
    rows = [
        {"method": s["method"]}
        | {
            why: f"{100 * s['failures'][why] / s['placements']:.1f}%"
            for why in reasons
            if s["failures"].get(why)
        }
        for s in with_reasons
    ]
    return (
        "\n\nWhy the failed placements failed (the first that applies; a share of all of "
        "the method's placements):\n\n"
        + markdown_table(rows, [("method", "method")] + [(w, w) for w in reasons])
    )


def _ppo_markdown(data: dict) -> str:
    if not data.get("ppo_curve"):
        return ""
    from coda.results import markdown_table

    points = [
        {
            "steps": f"{p['env_steps']}",
            "trials": f"{p['trials']:.0f}",
            "rate": f"{100 * p['executed_success']:.1f}% [{100 * p['low']:.1f}, "
            f"{100 * p['high']:.1f}]",
            "broken": f"{100 * p['broken']:.1f}%",
        }
        for p in data["ppo_curve"]
    ]
    return "\n\nPPO from scratch (no demonstration), executed after each step budget:\n\n" + (
        markdown_table(
            points,
            [
                ("steps", "environment steps"),
                ("trials", "trials (lifts) while learning"),
                ("rate", "executed success [95 % CI]"),
                ("broken", "broken"),
            ],
        )
    )


def paired_runs(a: dict, b: dict, method_a: str = "coda", method_b: str | None = None) -> dict:
    """`method_a` in grasp run `a` against `method_b` (default the same) in run `b`, on the
    cases (object, demonstration) and repertoire seeds both ran: the same placements, so the
    difference is paired. ValueError names what the runs do not share."""
    from coda.stats import interval, paired_difference

    method_b = method_b or method_a

    def outcomes(data: dict, method: str, which: str) -> dict:
        got = {(r["object"], r["set"], r["repertoire"]): r["outcomes"]
               for r in data.get("runs", []) if r.get("method") == method}
        if not got:
            raise ValueError(f"run {which} has no rows of method {method!r}")
        return got

    rows_a, rows_b = outcomes(a, method_a, "A"), outcomes(b, method_b, "B")
    shared = set(rows_a) & set(rows_b)
    cases = list(dict.fromkeys((o, s) for o, s, r in rows_a if (o, s, r) in shared))  # A's order
    if not cases:
        raise ValueError("the two runs share no case (object, demonstration, repertoire)")
    reps = sorted(set.intersection(*({r for o, s, r in shared if (o, s) == c} for c in cases)))
    if not reps:
        raise ValueError("the shared cases have no repertoire seed in common")
    lengths = {len(rows_a[c + (r,)]) for c in cases for r in reps}
    lengths |= {len(rows_b[c + (r,)]) for c in cases for r in reps}
    if len(lengths) != 1:
        raise ValueError(f"the runs executed different numbers of placements: {sorted(lengths)}")
    arr_a = np.array([[rows_a[c + (r,)] for r in reps] for c in cases], float)
    arr_b = np.array([[rows_b[c + (r,)] for r in reps] for c in cases], float)
    rate_a, rate_b = interval(arr_a), interval(arr_b)
    diff = paired_difference(arr_a, arr_b)
    per_case = [
        {"object": o, "set": s, "a": float(arr_a[i].mean()), "b": float(arr_b[i].mean())}
        for i, (o, s) in enumerate(cases)
    ]
    return {
        "a": a.get("command", ""), "b": b.get("command", ""),
        "a_rules": {"ablate": a.get("ablate", []), "enable": a.get("enable", []),
                    "algorithm": a.get("algorithm", "sarsa")},
        "method_a": method_a, "method_b": method_b,
        "cases": len(cases), "repertoires": reps, "placements": lengths.pop(),
        "rate_a": rate_a, "rate_b": rate_b, "difference": diff, "per_case": per_case,
    }


def paired_markdown(data: dict, label_a: str, label_b: str) -> str:
    from coda.results import markdown_table

    def pct(v: tuple) -> str:
        return f"{100 * v[0]:.1f}% [{100 * v[1]:.1f}, {100 * v[2]:.1f}]"

    d = data["difference"]
    head = (
        f"A: `{data['a']}`, method `{data['method_a']}`  \n"
        f"B: `{data['b']}`, method `{data['method_b']}`\n\n"
        f"Paired over the {data['cases']} cases both ran, repertoire seed(s) "
        f"{', '.join(map(str, data['repertoires']))}, {data['placements']} placements each "
        "(the same placements in both): 95 % bootstrap intervals over cases, repertoires and "
        f"placements. A ({label_a}) {pct(data['rate_a'])}, B ({label_b}) {pct(data['rate_b'])}; "
        f"**A minus B {100 * d[0]:+.1f} points [{100 * d[1]:+.1f}, {100 * d[2]:+.1f}]**.\n\n"
    )
    rows = [
        {"object": c["object"], "set": c["set"], "a": f"{100 * c['a']:.0f}%",
         "b": f"{100 * c['b']:.0f}%", "change": f"{100 * (c['a'] - c['b']):+.0f}"}
        for c in data["per_case"]
    ]
    cols = [("object", "object"), ("set", "demonstration"), ("a", f"A ({label_a})"),
            ("b", f"B ({label_b})"), ("change", "A minus B")]
    return head + markdown_table(rows, cols)


def run_label(data: dict, fallback: str) -> str:
    """What a grasp run changed, for a table: its ablated and enabled rule groups."""
    rules = data.get("a_rules", {})
    parts = [f"without {n}" for n in rules.get("ablate", [])]
    parts += [f"with {n}" for n in rules.get("enable", [])]
    if rules.get("algorithm", "sarsa") != "sarsa":
        parts.append(f"by {rules['algorithm']}")
    return ", ".join(parts) or fallback


def paired_many_markdown(pairs: list[dict], labels: list[str], label_b: str) -> str:
    """One row per A run against the same B: each run's rate and its paired difference."""
    from coda.results import markdown_table

    first = pairs[0]
    head = (
        f"B ({label_b}): `{first['b']}`, method `{first['method_b']}`. Each row is one run A, "
        f"method `{first['method_a']}`, paired with B on the cases, repertoire seeds and "
        "placements both ran; 95 % bootstrap intervals over cases, repertoires and "
        "placements. The commands of the A runs are in the JSON (`a`).\n\n"
    )
    rows = []
    for data, label in zip(pairs, labels):
        d = data["difference"]
        moved = sorted(data["per_case"], key=lambda c: -abs(c["a"] - c["b"]))[:3]
        rows.append({
            "run": label,
            "cases": f"{data['cases']} x {len(data['repertoires'])} x {data['placements']}",
            "a": f"{100 * data['rate_a'][0]:.1f}%",
            "b": f"{100 * data['rate_b'][0]:.1f}%",
            "diff": f"{100 * d[0]:+.1f} [{100 * d[1]:+.1f}, {100 * d[2]:+.1f}]",
            "moved": ", ".join(f"{c['object']} {100 * (c['a'] - c['b']):+.0f}" for c in moved
                               if c["a"] != c["b"]),
        })
    cols = [("run", "run A"), ("cases", "cases x repertoires x placements"), ("a", "A"),
            ("b", f"B ({label_b})"), ("diff", "A minus B [95 % CI]"),
            ("moved", "cases that moved most")]
    return head + markdown_table(rows, cols)
