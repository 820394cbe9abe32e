"""Child process for the kill -9 test: writes classes in a loop, printing each id once the write
returned. Also the deterministic content generator the test checks against."""

from __future__ import annotations

import sys

import numpy as np


def antigen_for(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    return np.stack([rng.uniform(0, 90, 5), rng.uniform(0, 20, 5)], axis=1)


def repertoire_for(i: int) -> dict:
    rng = np.random.default_rng(10_000 + i)
    m = 8
    return {
        "antibodies": np.stack([rng.uniform(0, 90, (m, 5)), rng.uniform(0, 20, (m, 5))], axis=2),
        "affinity": rng.random(m),
        "expected_reward": rng.random(m),
        "trial_success": np.ones(m),
        "trial_damage": np.zeros(m),
        "best_index": 0,
        "best_reward": 1.0 + i,
    }


def policy_for(i: int) -> dict:
    return {"q": np.full((16, 6), i, dtype=np.float32), "epsilon": 0.1, "i": i}


def main(path: str, start: int) -> None:
    from services.memory.store import MemoryStore

    store = MemoryStore(path, max_antibodies=8)
    print("open", flush=True)
    i = start
    while True:
        cid = store.new_class(antigen_for(i), object_spec=f"cube:{i}", meta={"i": i})
        print("new", cid, i, flush=True)
        store.store_outcome(cid, repertoire_for(i), policy_for(i), {"i": i})
        print("out", cid, i, flush=True)
        i += 1


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
