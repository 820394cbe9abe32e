"""Object specifications: `cube:0.05`, `hexprism:0.028x0.05`, `sphere:0.027`,
`cylinder:0.025x0.06`, `mesh:PATH.obj@SCALE`, `urdf:PATH@SCALE`, each with optional
`,mass=KG` and `,friction=MU` suffixes.

Sizes are metres: cube edge; hexprism circumradius x height; sphere radius; cylinder
radius x height. Shared because the glove's teacher, the hand simulator and the CLI all read it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

SHAPES = ("cube", "hexprism", "sphere", "cylinder", "mesh", "urdf")
_SIZE_COUNT = {"cube": 1, "hexprism": 2, "sphere": 1, "cylinder": 2}
MIN_SIZE_M = 0.005
MAX_SIZE_M = 0.5
DEFAULT_MASS_KG = 0.1
DEFAULT_FRICTION = 1.0


class ObjectSpecError(ValueError):
    """A spec that cannot describe an object; the message names the spec and the fault."""


@dataclass(frozen=True)
class ObjectSpec:
    shape: str
    size: tuple[float, ...] = ()
    path: str | None = None
    scale: float = 1.0
    mass: float = DEFAULT_MASS_KG
    friction: float = DEFAULT_FRICTION
    text: str = field(default="", compare=False)

    @property
    def half_width(self) -> float:
        """Half the width the fingers must span (metres); meshes report their scale."""
        if self.shape == "cube":
            return self.size[0] / 2
        if self.shape in ("hexprism", "sphere", "cylinder"):
            return self.size[0] * (math.sqrt(3) / 2 if self.shape == "hexprism" else 1.0)
        return 0.5 * self.scale

    @property
    def height(self) -> float:
        if self.shape == "cube":
            return self.size[0]
        if self.shape == "sphere":
            return 2 * self.size[0]
        if self.shape in ("hexprism", "cylinder"):
            return self.size[1]
        return self.scale

    def __str__(self) -> str:
        return self.text or format_spec(self)


def format_spec(spec: ObjectSpec) -> str:
    if spec.shape in ("mesh", "urdf"):
        body = f"{spec.shape}:{spec.path}@{spec.scale:g}"
    else:
        body = f"{spec.shape}:" + "x".join(f"{s:g}" for s in spec.size)
    if spec.mass != DEFAULT_MASS_KG:
        body += f",mass={spec.mass:g}"
    if spec.friction != DEFAULT_FRICTION:
        body += f",friction={spec.friction:g}"
    return body


def _number(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ObjectSpecError(f"object spec {spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(value) or value <= 0:
        raise ObjectSpecError(f"object spec {spec!r}: {what} must be a positive number, got {text}")
    return value


def parse_object_spec(text: str) -> ObjectSpec:
    """Parse a SPEC string; raise ObjectSpecError naming the spec and what is wrong."""
    spec = text.strip()
    if ":" not in spec:
        raise ObjectSpecError(
            f"object spec {text!r}: expected SHAPE:SIZE with SHAPE one of {', '.join(SHAPES)}"
        )
    shape, rest = spec.split(":", 1)
    shape = shape.strip().lower()
    if shape not in SHAPES:
        raise ObjectSpecError(
            f"object spec {text!r}: unknown shape {shape!r}; use one of {', '.join(SHAPES)}"
        )
    body, *options = rest.split(",")
    extras: dict[str, float] = {}
    for option in options:
        key, sep, value = option.partition("=")
        key = key.strip().lower()
        if not sep or key not in ("mass", "friction"):
            raise ObjectSpecError(
                f"object spec {text!r}: unknown option {option!r}; use mass=KG or friction=MU"
            )
        extras[key] = _number(value.strip(), key, text)
    if shape in ("mesh", "urdf"):
        path, sep, scale_text = body.rpartition("@")
        if not sep:
            path, scale_text = body, "1"
        path = os.path.expanduser(path.strip())
        if not path:
            raise ObjectSpecError(f"object spec {text!r}: missing file path")
        want = ".obj" if shape == "mesh" else ".urdf"
        if not path.lower().endswith(want):
            raise ObjectSpecError(f"object spec {text!r}: a {shape} path must end in {want}")
        return ObjectSpec(shape, (), path, _number(scale_text, "scale", text), text=spec, **extras)
    parts = body.lower().split("x")
    if len(parts) != _SIZE_COUNT[shape]:
        raise ObjectSpecError(
            f"object spec {text!r}: {shape} takes {_SIZE_COUNT[shape]} size(s) in metres "
            f"({'RADIUSxHEIGHT' if _SIZE_COUNT[shape] == 2 else 'SIZE'}), got {body!r}"
        )
    size = tuple(_number(p, "size", text) for p in parts)
    for s in size:
        if not MIN_SIZE_M <= s <= MAX_SIZE_M:
            raise ObjectSpecError(
                f"object spec {text!r}: size {s:g} m is outside {MIN_SIZE_M:g}..{MAX_SIZE_M:g} m"
            )
    return ObjectSpec(shape, size, text=spec, **extras)
