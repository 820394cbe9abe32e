"""Regenerate the shipped demonstrations in data/demos/ from the synthetic teacher.

Deterministic: the same code writes byte-identical files. Usage:
    .venv/bin/python scripts/make_demos.py [--out data/demos]
Other people on other objects, to try CODA on demonstrations the repo does not ship:
    .venv/bin/python scripts/make_demos.py --out DIR --people 4 5 --objects cube:0.045 ...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.glove.recording import extract
from services.glove.teacher import Person, demonstrate, write_csv
from shared.affinity import affinity
from shared.ranges import FINGERS

OBJECTS = ("cube:0.05", "hexprism:0.028x0.05", "sphere:0.027", "cylinder:0.025x0.06")
PEOPLE = (1, 2, 3)
ANTIGEN_PERSON = 1  # whose demonstration becomes the object's JSON antigen


def demo_seed(obj_index: int, person: int) -> int:
    return 100 * (obj_index + 1) + person


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "data/demos"))
    parser.add_argument("--objects", nargs="+", default=list(OBJECTS), metavar="SPEC")
    parser.add_argument(
        "--people",
        nargs="+",
        type=int,
        default=list(PEOPLE),
        metavar="N",
        help="seeds of the synthetic people (the shipped ones are 1 2 3)",
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    antigens = []
    for i, spec in enumerate(args.objects):
        shape = spec.split(":", 1)[0]
        for k in args.people:
            person = Person.from_seed(k)
            recording = demonstrate(spec, person, seed=demo_seed(i, k))
            path = out / f"{shape}-p{k}.csv"
            write_csv(recording, path)
            ex = extract(path)
            rows.append((path.name, spec, person, recording, ex))
            if k == ANTIGEN_PERSON:
                antigen = {
                    "angles_deg": [round(float(a), 2) for a in ex.antigen[:, 0]],
                    "forces_n": [round(float(f), 3) for f in ex.antigen[:, 1]],
                    "object": spec,
                    "glove": ex.glove,
                    "person": ex.person,
                    "source": path.name,
                }
                json_path = out / f"{shape}.json"
                json_path.write_text(json.dumps(antigen, indent=2) + "\n", encoding="utf-8")
                antigens.append((json_path.name, antigen))
    (out / "README.md").write_text(
        _readme(rows, antigens, args.objects, args.people), encoding="utf-8"
    )
    for name, *_ in rows:
        print(out / name)
    return 0


def _readme(rows, antigens, objects=OBJECTS, people=PEOPLE) -> str:
    lines = [
        "# Shipped demonstrations",
        "",
        "Synthetic human demonstrations from `services/glove/teacher.py`, written by",
        "`scripts/make_demos.py` (deterministic: rerunning it gives identical files). Each CSV",
        "is one grasp (reach, close, hold, maybe release) recorded by a seeded person wearing",
        "their own, imperfectly calibrated glove; its first line `# object: SPEC` names the",
        "object. `coda glove extract FILE` prints the antigen: the mean of the stable window.",
        "Each JSON file is the antigen of that object's `p1` recording, ready for `coda teach`.",
        "",
        "## Recordings",
        "",
        "| file | object | person | rate | frames | stable window (s) | "
        + " | ".join(f"{f} deg/N" for f in FINGERS)
        + " |",
        "|---|---|---|---|---|---|" + "---|" * len(FINGERS),
    ]
    for name, spec, person, _recording, ex in rows:
        w = ex.window
        cells = [f"{a:.1f} / {f:.2f}" for a, f in ex.antigen]
        lines.append(
            f"| `{name}` | `{spec}` | {person.name} | {person.rate_hz:g} Hz | {ex.frames} | "
            f"{w.start_s:.2f}..{w.end_s:.2f} | " + " | ".join(cells) + " |"
        )
    lines += [
        "",
        "## JSON antigens",
        "",
        "| file | object | angles_deg | forces_n |",
        "|---|---|---|---|",
    ]
    for name, antigen in antigens:
        angles = ", ".join(f"{a:g}" for a in antigen["angles_deg"])
        forces = ", ".join(f"{f:g}" for f in antigen["forces_n"])
        lines.append(f"| `{name}` | `{antigen['object']}` | {angles} | {forces} |")
    lines += [
        "",
        "## How far apart (Eq. 4, angles / 10 deg, forces / 1 N; recall threshold 1.5)",
        "",
        "| person | "
        + " | ".join(f"{_shape(a)} vs {_shape(b)}" for a, b in _pairs(objects))
        + " |",
        "|---|" + "---|" * len(_pairs(objects)),
    ]
    for k in people:
        by_spec = {spec: ex.antigen for _, spec, person, _rec, ex in rows if person.seed == k}
        cells = [f"{affinity(by_spec[a], by_spec[b]):.2f}" for a, b in _pairs(objects)]
        lines.append(f"| p{k} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Each shape has its own pattern across the fingers (cube on its flats with the little",
        "finger hooked under, hexagonal prism stepped, sphere curling away from the middle",
        "finger, cylinder wrapped evenly), so one person's four objects lie well beyond the",
        "recall threshold. People (seeds 1..3) differ in hand size, habits, grip, tremor, drift,",
        "sample rate, how much their repeated grasps vary, and their glove's per-finger",
        "calibration residual; see `docs/glove.md`.",
        "",
    ]
    return "\n".join(lines)


def _shape(spec: str) -> str:
    return spec.split(":", 1)[0]


def _pairs(specs):
    return [(a, b) for i, a in enumerate(specs) for b in specs[i + 1 :]]


if __name__ == "__main__":
    raise SystemExit(main())
