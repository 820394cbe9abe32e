"""`coda report RUN_DIR`: the chapter's pictures from a run's saved teach records.

Figures 7 and 10 (antigen, clones and repertoire per finger, angle against force), a reward
histogram, the SARSA learning curve, and grasp snapshots of the best antibodies.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from shared.ranges import FINGERS


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_record(run_dir: Path, index: int, demo: str, events: dict, outcome: dict) -> Path:
    """What a teach produced, kept for the report: one .npz per demonstration."""
    arrays = {"antigen": np.asarray(events["recall"]["antigen"])}
    if "antibodies" in events:
        arrays["clones"] = np.asarray(events["antibodies"]["antibodies"])
    if "repertoire" in events:
        rep = events["repertoire"]
        arrays["repertoire"] = np.asarray(rep["antibodies"])
        arrays["expected_reward"] = np.asarray(rep["expected_reward"])
        arrays["trial_success"] = np.asarray(rep["trial_success"]) & ~np.asarray(
            rep["trial_damage"]
        )
        arrays["best_index"] = np.array(rep["best_index"])
    curve = (outcome.get("stages") or {}).get("learning_curve")
    if curve:
        arrays["learning_curve"] = np.asarray(curve, float)
    meta = {
        "demo": demo,
        "object": outcome.get("object"),
        "response": outcome.get("response"),
        "success": outcome.get("success"),
        "best": outcome.get("best"),
    }
    path = run_dir / f"teach-{index:02d}.npz"
    np.savez_compressed(path, meta=json.dumps(meta), **arrays)
    return path


def _load(run_dir: Path) -> list[dict]:
    records = []
    for path in sorted(run_dir.glob("teach-*.npz")):
        with np.load(path) as z:
            rec = {k: z[k] for k in z.files if k != "meta"}
            rec["meta"] = json.loads(str(z["meta"]))
            rec["name"] = path.stem
        records.append(rec)
    return records


def figure_clones(rec: dict, path: Path) -> None:
    """Figure 7/10: per finger, angle against force: clones, repertoire, antigen."""
    plt = _plt()
    fig, axes = plt.subplots(1, 5, figsize=(16, 3.4), sharey=True)
    for f, ax in enumerate(axes):
        if "clones" in rec:
            c = rec["clones"]
            ax.scatter(c[:, f, 0], c[:, f, 1], s=4, c="tab:blue", alpha=0.3, label="clones")
        if "repertoire" in rec and len(rec["repertoire"]):
            r, ok = rec["repertoire"], rec["trial_success"].astype(bool)
            ax.scatter(r[ok, f, 0], r[ok, f, 1], s=16, c="tab:green", label="repertoire (passed)")
            ax.scatter(
                r[~ok, f, 0],
                r[~ok, f, 1],
                s=16,
                facecolors="none",
                edgecolors="tab:orange",
                label="repertoire (failed)",
            )
        a = rec["antigen"]
        ax.scatter([a[f, 0]], [a[f, 1]], marker="s", s=60, c="tab:red", label="antigen")
        ax.set_title(FINGERS[f])
        ax.set_xlabel("angle (deg)")
    axes[0].set_ylabel("force (N)")
    axes[-1].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{rec['meta']['demo']} — {rec['meta']['object']} ({rec['meta']['response']})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_rewards(records: list[dict], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for rec in records:
        if "expected_reward" in rec and len(rec["expected_reward"]):
            ax.hist(rec["expected_reward"], bins=20, alpha=0.5, label=rec["meta"]["demo"])
    ax.set_xlabel("expected reward of repertoire antibodies")
    ax.set_ylabel("count")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_learning(records: list[dict], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for rec in records:
        if "learning_curve" in rec:
            ax.plot(rec["learning_curve"], label=rec["meta"]["demo"])
    ax.set_xlabel("training episodes (binned)")
    ax.set_ylabel("mean return per episode")
    ax.set_title("SARSA learning curve")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def report(run_dir: str | Path, snapshots: bool = True) -> list[Path]:
    run_dir = Path(run_dir)
    records = _load(run_dir)
    if not records:
        raise FileNotFoundError(f"{run_dir}: no teach-*.npz records (run `make demo` first)")
    written = []
    for rec in records:
        out = run_dir / f"{rec['name']}-clones.png"
        figure_clones(rec, out)
        written.append(out)
    for name, fn in (("rewards.png", figure_rewards), ("learning.png", figure_learning)):
        fn(records, run_dir / name)
        written.append(run_dir / name)
    if snapshots:
        from services.hand.snapshot import snapshot

        seen = set()
        for rec in records:
            best = rec["meta"].get("best") or {}
            obj = rec["meta"].get("object")
            if not best or not obj or obj in seen:
                continue
            seen.add(obj)
            posture = np.column_stack([best["angles_deg"], best["forces_n"]])
            out = run_dir / f"{rec['name']}-grasp.png"
            snapshot(obj, posture, str(out))
            written.append(out)
    return written


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report", help="plots (Figures 7 and 10, rewards, learning, snapshots)"
    )
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--no-snapshots", action="store_true")

    def run(args: argparse.Namespace) -> int:
        try:
            written = report(args.run_dir, not args.no_snapshots)
        except FileNotFoundError as exc:
            print(f"coda report: {exc}", file=sys.stderr)
            return 2
        for path in written:
            print(path)
        return 0

    p.set_defaults(func=run)
