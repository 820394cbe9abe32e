"""`coda report RUN_DIR`: the chapter's pictures from a run's saved teach records, and an
`index.html` that lays them out with their numbers.

Per demonstration: Figures 7 and 10 (antigen, clones and repertoire per finger, angle against
force) for a primary response, or, for a secondary one, the recalled class beside the new
antigen; a grasp render of the best antibody before and after the lift with a caption strip
(object, success, lift, peak forces). Over the run: the repertoires' expected rewards and the
SARSA learning curves. Every figure has a title and a caption naming the object, the person,
the response and the outcome; axes are set from the bulk of the points (1st to 99th
percentile), and a note says how many lie outside.
"""

from __future__ import annotations

import argparse
import html
import json
import sys
from pathlib import Path

import numpy as np

from shared.ranges import ANGLE_MAX_DEG, ANGLE_MIN_DEG, FINGERS, FORCE_MAX_N, FORCE_MIN_N

COLORS = {
    "clones": "tab:blue",
    "passed": "tab:green",
    "failed": "tab:orange",
    "antigen": "tab:red",
    "recalled": "tab:purple",
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_record(
    run_dir: Path,
    index: int,
    demo: str,
    events: dict,
    outcome: dict,
    person: str | None = None,
) -> Path:
    """What a teach produced, kept for the report: one .npz per demonstration."""
    recall = events["recall"]
    arrays = {"antigen": np.asarray(recall["antigen"])}
    if recall.get("best") is not None:
        arrays["recalled_best"] = np.asarray(recall["best"])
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
        "person": person,
        "response": outcome.get("response"),
        "success": outcome.get("success"),
        "best": outcome.get("best"),
        "class_id": outcome.get("class_id") or recall.get("class_id"),
        "recall_hit": recall.get("hit"),
        "affinity_distance": recall.get("affinity"),
        "latency_s": outcome.get("latency_s"),
        "repertoire_size": outcome.get("repertoire_size"),
        "repertoire_success_rate": outcome.get("repertoire_success_rate"),
    }
    path = run_dir / f"teach-{index:02d}.npz"
    np.savez_compressed(path, meta=json.dumps(meta, default=float), **arrays)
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


def caption(meta: dict) -> str:
    """'cube-p1.csv: cube:0.05, person p1, primary response, grasp succeeded'."""
    person = meta.get("person") or "person not recorded"
    if meta.get("person"):
        person = f"person {meta['person']}"
    outcome = {True: "grasp succeeded", False: "grasp failed"}.get(meta.get("success"), "no grasp")
    return (
        f"{meta.get('demo')}: {meta.get('object')}, {person}, "
        f"{meta.get('response') or 'no'} response, {outcome}"
    )


def robust_limits(values: np.ndarray, lo: float, hi: float, margin: float) -> tuple[float, float]:
    """Axis limits from the 1st to 99th percentile of `values`, widened by `margin` and kept
    inside the physical range [lo, hi]; a lone point still gets a window `margin` wide."""
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if not len(values):
        return lo, hi
    a, b = np.percentile(values, [1, 99]) if len(values) > 20 else (values.min(), values.max())
    return max(lo, a - margin), min(hi, b + margin)


def figure_clones(rec: dict, path: Path) -> None:
    """Figure 7/10: per finger, angle against force: clones, repertoire, antigen."""
    plt = _plt()
    fig, axes = plt.subplots(1, 5, figsize=(16, 3.9), sharey=True)
    a = rec["antigen"]
    clones = rec.get("clones")
    rep = rec.get("repertoire")
    ok = rec["trial_success"].astype(bool) if rep is not None and len(rep) else None
    shown = [a[None]] + [x for x in (rep,) if x is not None and len(x)]
    bulk = [clones] if clones is not None else []
    pts = np.concatenate([s.reshape(-1, 5, 2) for s in shown + bulk])
    ylo, yhi = robust_limits(pts[:, :, 1], FORCE_MIN_N, FORCE_MAX_N, 0.5)
    outside = 0
    for f, ax in enumerate(axes):
        xlo, xhi = robust_limits(pts[:, f, 0], ANGLE_MIN_DEG, ANGLE_MAX_DEG, 3.0)
        if clones is not None:
            c = clones[:, f]
            ax.scatter(c[:, 0], c[:, 1], s=4, c=COLORS["clones"], alpha=0.3, label="clones")
            outside += int(
                np.sum((c[:, 0] < xlo) | (c[:, 0] > xhi) | (c[:, 1] < ylo) | (c[:, 1] > yhi))
            )
        if ok is not None:
            r = rep[:, f]
            ax.scatter(
                r[ok, 0], r[ok, 1], s=16, c=COLORS["passed"], label="repertoire, passed the trial"
            )
            ax.scatter(
                r[~ok, 0],
                r[~ok, 1],
                s=16,
                facecolors="none",
                edgecolors=COLORS["failed"],
                label="repertoire, failed the trial",
            )
        ax.scatter(
            [a[f, 0]], [a[f, 1]], marker="s", s=60, c=COLORS["antigen"], label="antigen (glove)"
        )
        ax.set_xlim(xlo, xhi)
        ax.set_ylim(ylo, yhi)
        ax.set_title(FINGERS[f])
        ax.set_xlabel("flex angle (deg)")
    axes[0].set_ylabel("fingertip force (N)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    n_clones = 0 if clones is None else len(clones)
    n_rep = 0 if rep is None else len(rep)
    note = f"{n_clones} clones, repertoire of {n_rep}" + (
        f" ({int(ok.sum())} passed the grasp trial)" if ok is not None else ""
    )
    if outside:
        note += f"; axes show the bulk (1st-99th percentile): {outside} clone points lie outside"
    fig.suptitle(f"Clones and repertoire per finger — {caption(rec['meta'])}\n{note}", fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_recall(rec: dict, records: list[dict], path: Path) -> None:
    """A secondary response: the new antigen beside the class memory recalled (its best
    posture, and its own antigen when this run taught it)."""
    plt = _plt()
    meta = rec["meta"]
    a = rec["antigen"]
    taught = next(
        (
            r
            for r in records
            if r is not rec
            and r["meta"].get("response") == "primary"
            and r["meta"].get("class_id") == meta.get("class_id")
        ),
        None,
    )
    best = rec.get("recalled_best")
    if best is None and meta.get("best"):
        best = np.column_stack([meta["best"]["angles_deg"], meta["best"]["forces_n"]])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    x = np.arange(len(FINGERS))
    series = [("new antigen", a, COLORS["antigen"], "s")]
    if taught is not None:
        series.append(("the class's antigen (taught earlier)", taught["antigen"], "tab:gray", "o"))
    if best is not None:
        series.append(("recalled best antibody", np.asarray(best), COLORS["recalled"], "*"))
    for ax, col, label, (lo, hi) in (
        (axes[0], 0, "flex angle (deg)", (ANGLE_MIN_DEG, ANGLE_MAX_DEG)),
        (axes[1], 1, "fingertip force (N)", (FORCE_MIN_N, FORCE_MAX_N)),
    ):
        for i, (name, posture, color, marker) in enumerate(series):
            ax.plot(x + (i - 1) * 0.08, posture[:, col], marker=marker, ls="-", c=color, label=name)
        values = np.concatenate([s[1][:, col] for s in series])
        ax.set_ylim(*robust_limits(values, lo, hi, 5.0 if col == 0 else 1.0))
        ax.set_xticks(x, FINGERS)
        ax.set_ylabel(label)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    dist = meta.get("affinity_distance")
    fig.suptitle(
        f"Secondary response: recalled class {meta.get('class_id') or '(id not recorded)'} — "
        f"{caption(meta)}\n"
        + (
            f"affinity distance {dist:.2f} (Eq. 4; 0 is an identical repeat)"
            if dist is not None
            else ""
        ),
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_rewards(records: list[dict], path: Path) -> None:
    """Expected reward of every repertoire antibody, one row per primary response."""
    plt = _plt()
    rows = [r for r in records if "expected_reward" in r and len(r["expected_reward"])]
    fig, ax = plt.subplots(figsize=(8.5, 1.8 + 0.55 * max(len(rows), 1)))
    rng = np.random.default_rng(0)
    values = np.concatenate([r["expected_reward"] for r in rows]) if rows else np.zeros(0)
    for i, rec in enumerate(rows):
        v = rec["expected_reward"]
        ok = rec["trial_success"].astype(bool)
        y = i + rng.uniform(-0.15, 0.15, len(v))
        ax.scatter(v[ok], y[ok], s=10, c=COLORS["passed"], label="passed the grasp trial")
        ax.scatter(v[~ok], y[~ok], s=10, c=COLORS["failed"], label="failed the grasp trial")
        ax.plot([np.median(v)] * 2, [i - 0.3, i + 0.3], c="k", lw=1.5, label="median")
    ax.set_yticks(range(len(rows)), [f"{r['meta']['demo']} ({r['meta']['object']})" for r in rows])
    if len(values):
        lo, hi = np.percentile(values, [1, 100])
        pad = max(0.01, 0.05 * (hi - lo))
        ax.set_xlim(lo - pad, hi + pad)
    ax.set_xlabel("expected reward of repertoire antibodies (task reward, chapter §7)")
    handles, labels = ax.get_legend_handles_labels()
    keep = dict(zip(labels, handles))
    ax.legend(keep.values(), keep.keys(), fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
    ax.set_title("Repertoire rewards, one row per primary response")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_learning(records: list[dict], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    n = 0
    for rec in records:
        if "learning_curve" in rec:
            curve = rec["learning_curve"]
            n = max(n, len(curve))
            ax.plot(
                np.linspace(0, 100, len(curve)),
                curve,
                label=f"{rec['meta']['demo']} ({rec['meta']['object']})",
            )
    ax.set_xlabel(f"training progress (% of episodes; each point the mean of 1/{n or 100} of them)")
    ax.set_ylabel("mean return per episode")
    ax.set_title("SARSA learning curve of each primary response")
    if n:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no primary response in this run", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_grasp(rec: dict, path: Path) -> dict:
    """The best antibody's grasp before and after the lift, with a caption strip; returns the
    trial's numbers (success, lift, peak forces)."""
    import services.hand.sim as hand_sim  # first: it imports pybullet without its banner
    from services.hand.snapshot import VIEWS, render

    plt = _plt()
    meta = rec["meta"]
    best = meta["best"]
    posture = np.column_stack([best["angles_deg"], best["forces_n"]])
    yaw, pitch = VIEWS["side"]
    with hand_sim.HandSim() as sim:
        sim.place(meta["object"], seed=0)
        sim.grasp(posture)
        before = render(sim, yaw=yaw, pitch=pitch)
        lift = sim.lift_test()
        after = render(sim, yaw=yaw, pitch=pitch)
        peak = sim.peak_force_n.copy()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    for ax, image, title in (
        (axes[0], before, "closed, before the lift"),
        (axes[1], after, "after the lift and shake"),
    ):
        ax.imshow(image)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    numbers = {
        "success": bool(lift["success"]),
        "lift_m": float(lift["lift_m"]),
        "peak_force_n": [float(v) for v in peak],
    }
    strip = (
        f"{meta['object']}: {'held' if lift['success'] else 'NOT held'} after the lift "
        f"(lifted {1000 * lift['lift_m']:.0f} mm); peak fingertip forces "
        + ", ".join(f"{name} {v:.1f}" for name, v in zip(FINGERS, peak))
        + " N"
    )
    fig.suptitle(f"Best antibody's grasp — {caption(meta)}", fontsize=10)
    fig.text(
        0.5,
        0.03,
        strip,
        ha="center",
        fontsize=9,
        bbox={"facecolor": "#eee", "edgecolor": "none", "pad": 4},
    )
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return numbers


def _pct(v) -> str:
    return "" if v is None else f"{100 * v:.0f}%"


def write_index(run_dir: Path, records: list[dict], figures: dict, grasps: dict) -> Path:
    """index.html: a table of the run's numbers, then every figure with its caption."""
    rows = []
    for rec in records:
        m = rec["meta"]
        best = m.get("best") or {}
        dist = m.get("affinity_distance")
        lat = m.get("latency_s")
        rows.append(
            "<tr>"
            + "".join(
                f"<td>{html.escape(str(v))}</td>"
                for v in (
                    m.get("demo"),
                    m.get("object"),
                    m.get("person") or "",
                    m.get("response"),
                    {True: "yes", False: "no"}.get(m.get("success"), ""),
                    "" if lat is None else f"{lat:.3f}",
                    m.get("repertoire_size") or "",
                    _pct(m.get("repertoire_success_rate")),
                    "" if best.get("reward") is None else f"{best['reward']:.3f}",
                    "" if dist is None else f"{dist:.2f}",
                )
            )
            + "</tr>"
        )
    head = "".join(
        f"<th>{h}</th>"
        for h in (
            "demonstration",
            "object",
            "person",
            "response",
            "success",
            "latency s",
            "repertoire",
            "pass rate",
            "best reward",
            "affinity distance",
        )
    )
    sections = []
    for title, items in figures.items():
        imgs = []
        for name, text in items:
            imgs.append(
                f'<figure><img src="{html.escape(name)}" alt="{html.escape(text)}">'
                f"<figcaption>{html.escape(text)}</figcaption></figure>"
            )
        sections.append(f"<h2>{html.escape(title)}</h2>\n" + "\n".join(imgs))
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>CODA run {html.escape(run_dir.name)}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1400px}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px}}
img{{max-width:100%}}figure{{margin:1em 0}}figcaption{{color:#444;font-size:90%}}</style>
</head><body>
<h1>CODA run {html.escape(run_dir.name)}</h1>
<p>One row per demonstration taught, in order. <i>Affinity distance</i>: the Eq. 4 distance
from the demonstration to the nearest class memory held, the one it recalled for a secondary
response (0 for an identical repeat; blank when memory held no class of its kind); <i>pass
rate</i>: the share of repertoire antibodies that passed the grasp trial.</p>
<table><tr>{head}</tr>
{chr(10).join(rows)}
</table>
{chr(10).join(sections)}
</body></html>
"""
    out = run_dir / "index.html"
    out.write_text(page)
    return out


def report(run_dir: str | Path, snapshots: bool = True) -> list[Path]:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such directory")
    records = _load(run_dir)
    if not records:
        raise FileNotFoundError(f"{run_dir}: no teach-*.npz records (run `make demo` first)")
    written: list[Path] = []
    figures: dict[str, list[tuple[str, str]]] = {"Each demonstration": []}
    grasps: dict[str, dict] = {}
    for rec in records:
        if rec["meta"].get("response") == "secondary":
            out = run_dir / f"{rec['name']}-recall.png"
            figure_recall(rec, records, out)
            text = "Secondary response, the recalled class beside the new antigen: " + caption(
                rec["meta"]
            )
        else:
            out = run_dir / f"{rec['name']}-clones.png"
            figure_clones(rec, out)
            text = "Clones and repertoire per finger (Figures 7 and 10): " + caption(rec["meta"])
        written.append(out)
        figures["Each demonstration"].append((out.name, text))
    figures["Over the run"] = []
    for name, fn, text in (
        ("rewards.png", figure_rewards, "Expected reward of the repertoire antibodies"),
        ("learning.png", figure_learning, "SARSA learning curves"),
    ):
        fn(records, run_dir / name)
        written.append(run_dir / name)
        figures["Over the run"].append((name, text))
    if snapshots:
        figures["Grasps"] = []
        seen = set()
        for rec in records:
            best = rec["meta"].get("best") or {}
            obj = rec["meta"].get("object")
            if not best or not obj or obj in seen:
                continue
            seen.add(obj)
            out = run_dir / f"{rec['name']}-grasp.png"
            grasps[rec["name"]] = figure_grasp(rec, out)
            written.append(out)
            figures["Grasps"].append(
                (
                    out.name,
                    "Best antibody's grasp, before and after the lift: " + caption(rec["meta"]),
                )
            )
    written.append(write_index(run_dir, records, figures, grasps))
    return written


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="pictures of a run and an index.html (clones, recalls, rewards, learning, grasps)",
        description="Reads the teach-*.npz records that `make demo` saves in its run "
        "directory and writes the figures and RUN_DIR/index.html beside them.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory, e.g. runs/demo-TIME")
    p.add_argument(
        "--no-snapshots",
        action="store_true",
        help="skip the grasp renders (they run the simulator: a few seconds each)",
    )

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
