"""In-process grasp benchmark of the immune stage: clone + select on a real HandSim, no bus.

`evaluate_demo` runs what the cloner and the evaluator services run for one demonstration —
`clone` then `select`, with every grasp trial on an in-process `HandSim` — and then measures
what the trainer would execute: the repertoire's best antibody, commanded directly, on
`exec_seeds` fresh placement-jitter seeds (never seeds the selection used). It also retrials
every repertoire antibody once on a fresh seed (`repertoire_fresh_success_rate`), which tells
whether the repertoire's success rate holds on placements the selection never saw.

Trial seeds: the selection's k-th trial (k = 0, 1, ...) uses seed + k; the executed grasp and
the repertoire retrial use seeds from `seed + EXEC_SEED_OFFSET` on. Deterministic per seed.

`python -m services.evaluator.bench [--json FILE]` measures the shipped demonstrations with the
current defaults and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from services.cloner.cloning import CloneConfig, clone
from services.evaluator.selection import SelectionConfig, select
from shared.ranges import POSTURE_SHAPE, held_cleanly
from shared.reward import RewardConfig
from shared.schemas import PLACEMENT_JITTER_M

JITTER_M = PLACEMENT_JITTER_M
EXEC_SEEDS = 20
EXEC_SEED_OFFSET = 1_000_000
DEMO_DIR = Path(__file__).resolve().parents[2] / "data" / "demos"


def _antigen(path_or_antigen) -> tuple[np.ndarray, str | None, str]:
    """(antigen, object named by the recording or None, label)."""
    if isinstance(path_or_antigen, (str, Path)):
        from services.glove.recording import extract

        ex = extract(path_or_antigen)
        return ex.antigen, ex.object, Path(path_or_antigen).name
    arr = np.asarray(path_or_antigen, dtype=np.float64)
    if arr.shape != POSTURE_SHAPE:
        raise ValueError(f"antigen must have shape (5, 2), got {arr.shape}")
    return arr, None, "antigen"


def _passed(result) -> bool:
    return held_cleanly(result.to_dict())


def evaluate_demo(
    path_or_antigen,
    object_spec: str | None = None,
    clone_cfg: CloneConfig | None = None,
    selection_cfg: SelectionConfig | None = None,
    reward_cfg: RewardConfig | None = None,
    seed: int = 0,
    sim=None,
    exec_seeds: int = EXEC_SEEDS,
    jitter_m: float = JITTER_M,
    retrial_repertoire: bool = True,
) -> dict:
    """Clone + select one demonstration on an in-process HandSim; JSON-ready summary.

    `path_or_antigen`: a demo file (JSON antigen or CSV recording) or a (5, 2) antigen.
    `object_spec` defaults to the object the recording names. `sim`: a HandSim to reuse (its
    object cache makes trials cheaper); a fresh one is made and closed otherwise. The clone and
    selection generators are both seeded from `seed`, as the services derive theirs.
    """
    antigen, named, label = _antigen(path_or_antigen)
    obj = object_spec or named
    if not obj:
        raise ValueError(f"{label}: no object spec given and the recording names none")
    clone_cfg = CloneConfig() if clone_cfg is None else clone_cfg
    selection_cfg = SelectionConfig() if selection_cfg is None else selection_cfg
    reward_cfg = RewardConfig() if reward_cfg is None else reward_cfg
    own = sim is None
    if own:
        from services.hand.sim import HandSim

        sim = HandSim()
    try:
        counter = [0]
        trial_s = [0.0]
        first_pass: list[int] = []

        def run_trials(postures: np.ndarray) -> list[dict]:
            t = time.perf_counter()
            out = []
            for posture in postures:
                out.append(sim.trial(obj, posture, seed=seed + counter[0], jitter_m=jitter_m))
                counter[0] += 1
                if not first_pass and _passed(out[-1]):
                    first_pass.append(counter[0])
            trial_s[0] += time.perf_counter() - t
            return [r.to_dict() for r in out]

        raw = sim.trial(obj, antigen, seed=seed + EXEC_SEED_OFFSET - 1, jitter_m=jitter_m)
        t0 = time.perf_counter()
        rng = np.random.default_rng(seed)
        batch = clone(antigen, clone_cfg, rng)
        rep = select(antigen, batch, run_trials, selection_cfg, reward_cfg, rng)
        wall = time.perf_counter() - t0

        exec_ok = 0
        best = rep.best
        base = seed + EXEC_SEED_OFFSET
        if best is not None:
            exec_ok = sum(
                _passed(sim.trial(obj, best, seed=base + k, jitter_m=jitter_m))
                for k in range(exec_seeds)
            )
        fresh = None
        if retrial_repertoire and len(rep):
            fresh = float(
                np.mean(
                    [
                        _passed(sim.trial(obj, ab, seed=base + exec_seeds + k, jitter_m=jitter_m))
                        for k, ab in enumerate(rep.antibodies)
                    ]
                )
            )
    finally:
        if own:
            sim.close()
    return {
        "demo": label,
        "object": obj,
        "seed": seed,
        "antigen": antigen.tolist(),
        "raw_demo_passed": _passed(raw),
        "repertoire_size": len(rep),
        "repertoire_success_rate": float(rep.success_rate),
        "repertoire_fresh_success_rate": fresh,
        "trials_used": int(rep.trials_used),
        "generations": int(rep.generations),
        "first_pass_trial": first_pass[0] if first_pass else None,
        "best": None if best is None else best.tolist(),
        "best_reward": rep.best_reward,
        "best_affinity": rep.best_affinity,
        "executed_success_rate": exec_ok / exec_seeds if exec_seeds else None,
        "exec_seeds": exec_seeds,
        "wall_s": wall,
        "trial_s": trial_s[0],
        "history": rep.history,
    }


def shipped_demos(directory: Path = DEMO_DIR) -> list[Path]:
    """The shipped CSV recordings, in file-name order."""
    return sorted(directory.glob("*.csv"))


def bench_demos(
    paths: Sequence[Path] | None = None,
    clone_cfg: CloneConfig | None = None,
    selection_cfg: SelectionConfig | None = None,
    reward_cfg: RewardConfig | None = None,
    seed: int = 0,
    exec_seeds: int = EXEC_SEEDS,
) -> dict:
    """`evaluate_demo` over demos (default: all shipped) with one shared HandSim."""
    from services.hand.sim import HandSim

    paths = shipped_demos() if paths is None else list(paths)
    rows = []
    with HandSim() as sim:
        for path in paths:
            rows.append(
                evaluate_demo(
                    path, None, clone_cfg, selection_cfg, reward_cfg, seed, sim, exec_seeds
                )
            )
    return {
        "seed": seed,
        "rows": rows,
        "median_wall_s": statistics.median(r["wall_s"] for r in rows) if rows else None,
    }


def markdown(result: dict) -> str:
    """The per-demo table."""
    header = (
        "| demo | raw demo | repertoire | rep. success | rep. fresh | executed | trials "
        "| gens | first pass | wall s |"
    )
    lines = [header, "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        fresh = r["repertoire_fresh_success_rate"]
        lines.append(
            f"| {r['demo']} | {'pass' if r['raw_demo_passed'] else 'fail'} "
            f"| {r['repertoire_size']} | {100 * r['repertoire_success_rate']:.0f} % "
            f"| {'-' if fresh is None else f'{100 * fresh:.0f} %'} "
            f"| {100 * r['executed_success_rate']:.0f} % | {r['trials_used']} "
            f"| {r['generations']} | {r['first_pass_trial'] or '-'} | {r['wall_s']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demos", nargs="*", type=Path, help="demo files (default: shipped)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--exec-seeds", type=int, default=EXEC_SEEDS)
    parser.add_argument("--json", type=Path, help="also write the full result here")
    args = parser.parse_args(argv)
    result = bench_demos(args.demos or None, seed=args.seed, exec_seeds=args.exec_seeds)
    print(markdown(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
