"""RL from scratch, the sample-efficiency anchor of `coda bench grasp --method ppo`.

PPO (stable-baselines3, the optional extra `pip install .[rl]`) learns each object on
`coda/HandGrasp-v0` with no demonstration; its deterministic policy is then executed under the
benchmark's own placement seeds, so its outcomes pair with every other method's. The budget is
environment steps (`--ppo-steps`, checkpoints on the way), and each lift the agent tries is a
grasp trial, counted like the trials CODA, random and cma-es spend.
"""

from __future__ import annotations

import numpy as np

PPO_STEPS = (2048, 8192, 32768)  # checkpoints: executed after each; the last is the budget
MAX_STEPS = 40  # the env's registered episode length
MISSING = (
    "--method ppo needs stable-baselines3 and torch: pip install '.[rl]' "
    "(CPU torch: add --extra-index-url https://download.pytorch.org/whl/cpu)"
)


class MissingExtra(RuntimeError):
    """The optional `rl` extra is not installed."""


def require_rl() -> None:
    """Fail before any trial, naming the extra, when stable-baselines3 is not installed."""
    try:
        import stable_baselines3  # noqa: F401
    except ImportError as exc:
        raise MissingExtra(MISSING) from exc


def ppo_checkpoints(steps) -> list[int]:
    """Sorted, distinct step budgets, each a multiple of PPO's 2048-step rollout."""
    out = sorted({int(s) for s in steps})
    if not out or out[0] < 2048 or any(s % 2048 for s in out):
        raise ValueError(f"--ppo-steps must be multiples of 2048, at least 2048; got {steps}")
    return out


def _counting(env):
    """Count the grasp trials (lifts) the agent runs while it learns."""
    import gymnasium as gym

    class TrialCounter(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.trials = self.episodes = 0

        def reset(self, **kwargs):
            self.episodes += 1
            return self.env.reset(**kwargs)

        def step(self, action):
            out = self.env.step(action)
            if out[4].get("lifted"):
                self.trials += 1
            return out

    return TrialCounter(env)


NEVER_LIFTED = "never lifted"  # the episode limit cut it before the policy lifted: no trial ran


def execute_policy(model, env, placements: list[int]) -> dict:
    """Run the policy once per placement seed; an episode that never lifts is a failure.
    `failure` is the env's reason (shared.ranges.FAILURES), or NEVER_LIFTED, "" on success."""
    ok, broken, damage, failure = [], [], [], []
    for seed in placements:
        obs, info = env.reset(options={"placement_seed": int(seed)})
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        ok.append(bool(info.get("success", False)))
        broken.append(bool(info.get("broken", False)))
        damage.append(bool(info.get("damage", False)))
        failure.append("" if ok[-1] else info.get("failure") or NEVER_LIFTED)
    return {"ok": ok, "broken": broken, "damage": damage, "failure": failure}


def train_and_execute(job: dict) -> dict:
    """PPO on one object from one seed: the executed outcomes at every checkpoint."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO

    import coda  # noqa: F401  (registers coda/HandGrasp-v0)
    from services.hand import ENV_ID

    torch.set_num_threads(1)  # one core per worker process
    env = _counting(gym.make(ENV_ID, obj=job["object"], max_episode_steps=MAX_STEPS))
    test_env = gym.make(ENV_ID, obj=job["object"], max_episode_steps=MAX_STEPS)
    model = PPO("MlpPolicy", env, seed=job["seed"], verbose=0, device="cpu")
    curve, done = [], 0
    for budget in job["checkpoints"]:
        model.learn(total_timesteps=budget - done, reset_num_timesteps=done == 0)
        done = budget
        executed = execute_policy(model, test_env, job["placements"])
        curve.append(
            {"env_steps": budget, "trials": env.trials, "episodes": env.episodes}
            | executed
        )
    env.close()
    test_env.close()
    return {"object": job["object"], "seed": job["seed"], "curve": curve}


def ppo_rows(
    objects: list[str], repertoires: int, placements: list[int], steps, workers: int
) -> dict[tuple[str, int], dict]:
    """(object, repertoire seed) -> its PPO curve, one training per object and seed (PPO sees no
    demonstration, so every person's case of that object shares it)."""
    from coda.workers import worker_pool

    from coda.progress import each

    checkpoints = ppo_checkpoints(steps)
    jobs = [
        {"object": o, "seed": r, "checkpoints": checkpoints, "placements": placements}
        for o in objects
        for r in range(repertoires)
    ]
    out = {}
    n_proc = max(1, min(workers, len(jobs)))
    with worker_pool(n_proc) as pool:
        trainings = pool.imap(train_and_execute, jobs)
        for job, got in each(jobs, trainings, lambda j: (
            f"PPO {j['object']} seed {j['seed']}, {checkpoints[-1]} steps ({n_proc} processes)"
        )):
            out[(job["object"], job["seed"])] = got
    return out


def curve_summary(rows: list[dict]) -> list[dict]:
    """Executed success of PPO at each checkpoint, pooled over its rows, with intervals."""
    from coda.stats import interval

    if not rows:
        return []
    points = []
    for k, point in enumerate(rows[0]["curve"]):
        by_case: dict[tuple, dict[int, list]] = {}
        for r in rows:
            by_case.setdefault((r["object"], r["set"]), {})[r["repertoire"]] = r["curve"][k]["ok"]
        arr = np.array([[reps[i] for i in sorted(reps)] for reps in by_case.values()], float)
        mean, lo, hi = interval(arr)
        points.append(
            {
                "env_steps": point["env_steps"],
                "trials": float(np.mean([r["curve"][k]["trials"] for r in rows])),
                "executed_success": mean,
                "low": lo,
                "high": hi,
                "broken": float(np.mean([np.mean(r["curve"][k]["broken"]) for r in rows])),
            }
        )
    return points


EFFICIENCY_METHODS = ("coda", "coda-no-sarsa", "cma-es", "random")
RATE = ("executed_success", "low", "high", "broken")


def efficiency(source, splits: list[str]) -> dict:
    """Executed success against trials used, per split: CODA, cma-es and random from the
    split's `coda bench grasp` JSON, PPO's checkpoints from its `--methods ppo` run's JSON."""
    import json
    from pathlib import Path

    out = {"splits": {}}
    for split in splits:
        main, ppo = Path(source) / f"grasp-{split}.json", Path(source) / f"grasp-ppo-{split}.json"
        for path, how in (
            (main, f"coda bench grasp --split {split} --results docs/RESULTS.md"),
            (ppo, f"coda bench grasp --split {split} --methods ppo --repertoires 1 "
                  f"--section grasp-ppo-{split} --results docs/RESULTS.md"),
        ):
            if not path.exists():
                raise ValueError(f"{path} is missing: make it with `{how}`")
        grasp, rl = json.loads(main.read_text()), json.loads(ppo.read_text())
        if not rl.get("ppo_curve"):
            raise ValueError(f"{ppo} has no PPO curve: it was not a --methods ppo run")
        if set(rl["objects"]) != set(grasp["objects"]) or rl["seeds"] != grasp["seeds"]:
            raise ValueError(
                f"{ppo} and {main} were run on other objects or placements; rerun one of them"
            )
        points = [
            {"method": s["method"], "trials": s["trials"], "env_steps": None,
             "demonstrations": 0 if s["method"] == "random" else 1}
            | {k: s[k] for k in RATE}
            for s in grasp["summary"]
            if s["method"] in EFFICIENCY_METHODS
        ]
        points += [
            {"method": "ppo", "demonstrations": 0}
            | {k: p[k] for k in ("trials", "env_steps", *RATE)}
            for p in rl["ppo_curve"]
        ]
        out["splits"][split] = {
            "points": points,
            "objects": len(grasp["objects"]),
            "seeds": grasp["seeds"],
            "sources": [_shown(main), _shown(ppo)],
        }
    return out


def _shown(path) -> str:
    """A path as the reader would type it: relative to the project when inside it."""
    from coda.results import ROOT

    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def efficiency_markdown(data: dict, figure: str) -> str:
    from coda.results import markdown_table

    parts = [
        "Executed success (lifted, held through the hold and both shakes, not broken, no "
        "damage) against the grasp trials each method spent, on the same objects and "
        "placements. CODA, cma-es and random spend CODA's trial budget from one demonstration "
        "(random ignores it); PPO learns from scratch on `coda/HandGrasp-v0`, and every lift it "
        "tries while learning is a trial. 95 % bootstrap intervals over cases, repertoires "
        "(PPO: training seeds) and placements.",
        f"![executed success against trials]({figure})",
    ]
    for split, got in data["splits"].items():
        rows = [
            {
                "method": p["method"],
                "demos": p["demonstrations"],
                "trials": f"{p['trials']:.0f}",
                "steps": "" if p["env_steps"] is None else f"{p['env_steps']}",
                "rate": f"{100 * p['executed_success']:.1f}% [{100 * p['low']:.1f}, "
                f"{100 * p['high']:.1f}]",
                "broken": f"{100 * p['broken']:.1f}%",
            }
            for p in got["points"]
        ]
        parts.append(
            f"**{split} split** ({got['objects']} objects, {got['seeds']} placements per "
            f"case; from {', '.join(got['sources'])}):\n\n"
            + markdown_table(
                rows,
                [
                    ("method", "method"),
                    ("demos", "demonstrations"),
                    ("trials", "grasp trials"),
                    ("steps", "PPO environment steps"),
                    ("rate", "executed success [95 % CI]"),
                    ("broken", "broken"),
                ],
            )
        )
    return "\n\n".join(parts)


def figure_efficiency(data: dict, path) -> None:
    """One panel per split: success against trials (log scale), PPO as a curve."""
    from coda.report import _plt

    plt = _plt()
    splits = data["splits"]
    fig, axes = plt.subplots(1, len(splits), figsize=(5.5 * len(splits), 4), squeeze=False)
    for ax, (split, got) in zip(axes[0], splits.items()):
        ppo = [p for p in got["points"] if p["method"] == "ppo"]
        x = [max(p["trials"], 1) for p in ppo]
        y = [100 * p["executed_success"] for p in ppo]
        err = [[100 * (p["executed_success"] - p["low"]) for p in ppo],
               [100 * (p["high"] - p["executed_success"]) for p in ppo]]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label="ppo (from scratch)")
        for k, (p, trials) in enumerate(zip(ppo, x)):
            ax.annotate(f"{p['env_steps']} steps", (trials, 100 * p["executed_success"]),
                        textcoords="offset points", xytext=(-20, 8 + 11 * k), fontsize=7)
        others = [p for p in got["points"] if p["method"] != "ppo"]
        for k, p in enumerate(others):  # side by side: they share CODA's trial budget
            spread = 1.0 + 0.12 * (k - (len(others) - 1) / 2)
            ax.errorbar([max(p["trials"], 1) * spread], [100 * p["executed_success"]],
                        yerr=[[100 * (p["executed_success"] - p["low"])],
                              [100 * (p["high"] - p["executed_success"])]],
                        marker="s", capsize=3, linestyle="none", label=p["method"])
        ax.set_xscale("log")
        every = [max(p["trials"], 1) for p in got["points"]]
        ax.set_xlim(min(every) / 2, max(every) * 4)
        ax.set_ylim(-2, 102)
        ax.set_xlabel("grasp trials used")
        ax.set_ylabel("executed success (%)")
        ax.set_title(f"{split} split")
        ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
