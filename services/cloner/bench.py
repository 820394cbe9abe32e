"""Throughput of the immune stage: clones/s and affinity + reward evaluations/s per batch size.

Wall time (time.perf_counter) of `clone` with the default operators, and of Eq. 4 affinity plus
the task reward over the cloned batch; the median of `repeats` runs after one warm-up. Pure
logic, no bus: `coda bench immune` wraps it. A (1e6, 5, 2) float64 batch is 80 MB, and the
pipeline holds a few such arrays at a time.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence

import numpy as np

from services.cloner.cloning import CloneConfig, clone
from shared.affinity import affinity
from shared.reward import RewardConfig, reward

# A cube grasp as the glove gives it (angles in degrees, forces in newtons).
BENCH_ANTIGEN = np.array([[50.0, 3.0], [45.0, 2.0], [45.0, 2.0], [40.0, 1.5], [35.0, 1.0]])


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_immune(
    n_values: Sequence[int] = (500, 1_000_000), seed: int = 0, repeats: int = 3
) -> dict:
    """Measure clones/s and evaluations/s for each N; returns a JSON-ready dict.

    {"seed", "repeats", "results": [{"n", "clone_s", "clones_per_s", "eval_s",
    "evals_per_s"}, ...]}; each *_s is the median wall time of one whole batch.
    """
    from coda.progress import step

    reward_cfg = RewardConfig()
    results = []
    for n in n_values:
        step(f"clone and evaluate N = {n:,} ({repeats} repeats)", total=len(n_values))
        cfg = CloneConfig(n=int(n), seed=seed)
        rng = np.random.default_rng(seed)
        clone_s = _median_time(lambda cfg=cfg, rng=rng: clone(BENCH_ANTIGEN, cfg, rng), repeats)
        batch = clone(BENCH_ANTIGEN, cfg, np.random.default_rng(seed))

        def evaluate(batch=batch):
            return affinity(batch, BENCH_ANTIGEN), reward(batch, BENCH_ANTIGEN, reward_cfg)

        eval_s = _median_time(evaluate, repeats)
        del batch
        results.append(
            {
                "n": int(n),
                "clone_s": clone_s,
                "clones_per_s": n / clone_s,
                "eval_s": eval_s,
                "evals_per_s": n / eval_s,
            }
        )
    return {"seed": seed, "repeats": repeats, "results": results}
