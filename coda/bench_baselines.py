"""`coda bench baselines`: fit the benchmark's demonstration-free and fixed-map baselines on the
dev split only, and write them to coda/baselines.json for `coda bench grasp` to use.

- fixed: the one posture (every finger at one flex, one force limit for the thumb and one for
  the fingers) that holds the most dev objects, from a grid; ties go to the gentler posture.
- posture-only: the one force limit that, put in place of the demonstration's forces, holds
  the most dev demonstrations.
- retarget: per finger, robot = gain * glove + offset for flex and for force, least squares
  from every dev person's demonstration of every dev object to the grid posture that held that
  object best (what an engineer calibrating a glove-to-hand map on dev data would get).
The test split is never touched here.
"""

from __future__ import annotations

import itertools
from coda.workers import worker_pool
import time

import numpy as np

from coda.bench_grasp import (
    BASELINES_FILE,
    JITTER_M,
    PERSONS,
    person_demonstration,
    split_cases,
    split_objects,
)
from shared.ranges import N_FINGERS

FIT_BASE_SEED = 20_000  # placements for fitting, apart from the benchmark's own
ANGLES = (45.0, 60.0, 75.0, 90.0)
THUMB_N = (1.0, 2.0, 3.0, 5.0)
FINGER_N = (0.5, 1.0, 2.0, 3.0)
CONSTANT_N = (0.5, 1.0, 2.0, 3.0, 5.0)


def grid() -> list[np.ndarray]:
    return [
        np.column_stack([np.full(N_FINGERS, a), [t, f, f, f, f]])
        for a, t, f in itertools.product(ANGLES, THUMB_N, FINGER_N)
    ]


def _held(job) -> list[float]:
    """Success rate of each posture on one object over `placements` placements."""
    from services.hand.sim import HandSim

    obj, postures, placements = job
    with HandSim() as sim:
        return [
            float(np.mean([
                sim.trial(obj, p, FIT_BASE_SEED + s, JITTER_M).success for s in range(placements)
            ]))
            for p in postures
        ]


def fit_baselines(placements: int = 2, workers: int = 2) -> dict:
    from coda.progress import step

    t0 = time.perf_counter()
    objects = split_objects("dev")
    postures = grid()
    step(f"{len(postures)} grid postures x {len(objects)} dev objects", total=3)
    with worker_pool(workers) as pool:
        rates = np.array(pool.map(_held, [(o, postures, placements) for o in objects]))
        mean = rates.mean(axis=0)
        gentle = np.array([p[:, 1].sum() for p in postures])
        best = int(np.lexsort((gentle, -mean))[0])
        per_object = {o: postures[int(np.lexsort((gentle, -rates[i]))[0])]
                      for i, o in enumerate(objects)}
        step("posture-only constants on dev demonstrations")
        pairs = split_cases("dev", len(PERSONS["dev"]))
        antigens = {(o, p): person_demonstration(o, p) for o, p in pairs}
        jobs = []
        for c, (o, p) in itertools.product(CONSTANT_N, split_cases("dev", 1)):
            post = antigens[(o, p)].copy()
            post[:, 1] = c
            jobs.append((o, [post], placements))
        flat = [r[0] for r in pool.map(_held, jobs)]
    per_c = np.array(flat).reshape(len(CONSTANT_N), -1).mean(axis=1)
    constant = float(CONSTANT_N[int(np.argmax(per_c))])
    step("retarget map by least squares")
    glove = np.array([antigens[k] for k in antigens])  # (K, 5, 2)
    robot = np.array([per_object[o] for o, _ in antigens])
    gain, offset = np.ones((N_FINGERS, 2)), np.zeros((N_FINGERS, 2))
    for f, col in itertools.product(range(N_FINGERS), range(2)):
        x, y = glove[:, f, col], robot[:, f, col]
        if np.ptp(x) > 1e-9:
            gain[f, col], offset[f, col] = np.polyfit(x, y, 1)
        else:
            gain[f, col], offset[f, col] = 0.0, float(y.mean())
    return {
        "split": "dev",
        "placements": placements,
        "objects": objects,
        "fixed": {
            "posture": postures[best].tolist(),
            "dev_success": float(mean[best]),
            "grid": {"angles_deg": ANGLES, "thumb_n": THUMB_N, "finger_n": FINGER_N},
            "runner_up_success": float(np.sort(mean)[-2]),
        },
        "posture-only": {
            "force_n": constant,
            "dev_success_by_force": dict(zip(map(str, CONSTANT_N), map(float, per_c))),
        },
        "retarget": {
            "gain": gain.tolist(),
            "offset": offset.tolist(),
            "pairs": len(antigens),
        },
        "per_object_best": {o: p.tolist() for o, p in per_object.items()},
        "per_object_best_success": {o: float(rates[i].max()) for i, o in enumerate(objects)},
        "wall_s": time.perf_counter() - t0,
    }


def write_baselines(data: dict) -> None:
    import json

    BASELINES_FILE.write_text(json.dumps(data, indent=1) + "\n")
