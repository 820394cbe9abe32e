"""Object specifications: `cube:0.05`, `box:0.02x0.09x0.03`, `hexprism:0.028x0.05`,
`sphere:0.027`, `cylinder:0.025x0.06`, `mesh:PATH.obj@SCALE`, `urdf:PATH@SCALE`, each with
optional `,mass=KG`, `,friction=MU`, `,break=N` and `,grasp=TYPE` suffixes; or the name of an
everyday object from the catalogue (`egg`, `bottle`, `egg,mass=0.07`; shared/catalogue.toml).

Sizes are metres: cube edge; box x (across the thumb-finger gap) x y (along it) x z (height);
hexprism circumradius x height; sphere radius; cylinder radius x height. `break` is the contact
force in newtons, from any one finger, that crushes the object (none: it cannot break). Shared
because the glove's teacher, the hand simulator and the CLI all read it.
"""

from __future__ import annotations

import functools
import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from shared.ranges import is_number

SHAPES = ("cube", "box", "hexprism", "sphere", "cylinder", "mesh", "urdf")
_SIZE_COUNT = {"cube": 1, "box": 3, "hexprism": 2, "sphere": 1, "cylinder": 2}
_SIZE_NAMES = {1: "SIZE", 2: "RADIUSxHEIGHT", 3: "XxYxZ"}
# How a person holds it (Feix et al.'s GRASP taxonomy, coarsened): `power` wraps the fingers
# and the thumb round it, `tripod` holds it on the thumb, index and middle pads, `pinch` between
# the thumb and index pads, `lateral` between the thumb pad and the side of the index.
GRASP_TYPES = ("power", "tripod", "pinch", "lateral")
CATALOGUE_FILE = Path(__file__).with_name("catalogue.toml")
MIN_SIZE_M = 0.005
MAX_SIZE_M = 0.5
DEFAULT_MASS_KG = 0.1
DEFAULT_FRICTION = 1.0
# What the simulation can stand for: below 2 g pybullet's contacts throw the object out of a
# closing hand (at 1e-9 kg it is not there at all); far above what a hand of this size lifts,
# or a friction coefficient no pair of everyday materials has, or a break force no touch can
# stay under or any reach, a value is a slip of the keyboard, not an object
OPTION_RANGES = {
    "mass": (0.002, 10.0, "kg"),
    "friction": (0.05, 2.0, ""),
    "break": (0.1, 1000.0, "N"),
}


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
    break_n: float | None = None  # crush force on the object from any one finger; None: none
    grasp: str | None = None  # how a person holds it (GRASP_TYPES); None: from shape and size
    name: str | None = None  # its catalogue name, if it came from there
    text: str = field(default="", compare=False)

    @property
    def half_width(self) -> float:
        """Half the width the fingers must span (metres); meshes report their scale."""
        if self.shape in ("cube", "box"):
            return self.size[0] / 2
        if self.shape in ("hexprism", "sphere", "cylinder"):
            return self.size[0] * (math.sqrt(3) / 2 if self.shape == "hexprism" else 1.0)
        extent = file_extent(self)  # meshes and URDFs: across their narrower side
        return 0.5 * min(extent[0], extent[1]) if extent else 0.5 * self.scale

    @property
    def height(self) -> float:
        if self.shape == "cube":
            return self.size[0]
        if self.shape == "box":
            return self.size[2]
        if self.shape == "sphere":
            return 2 * self.size[0]
        if self.shape in ("hexprism", "cylinder"):
            return self.size[1]
        extent = file_extent(self)
        return extent[2] if extent else self.scale

    def __str__(self) -> str:
        return self.text or format_spec(self)


def file_extent(spec: ObjectSpec) -> tuple[float, float, float] | None:
    """The (x, y, z) size in metres of a mesh or URDF object, from its file: an OBJ's vertex
    bounds times the scale; a URDF's first collision geometry (a mesh with its own scale, a
    box, a sphere or a cylinder) times the global scale. None when the file cannot be read
    (the simulator names the file when it loads it)."""
    if spec.shape not in ("mesh", "urdf") or not spec.path:
        return None
    return _file_extent(spec.shape, spec.path, spec.scale)


def find_file(path: str) -> str | None:
    """A mesh or URDF file as given, else relative to pybullet_data; None when neither is."""
    if os.path.isfile(path):
        return path
    if not os.path.isabs(path):
        try:
            import pybullet_data
        except ImportError:
            return None
        candidate = os.path.join(pybullet_data.getDataPath(), path)
        if os.path.isfile(candidate):
            return candidate
    return None


def obj_vertex_bounds(path: str) -> tuple[list[float], list[float]]:
    """(min corner, max corner) of an OBJ file's vertices: OSError when it cannot be read,
    ValueError when a vertex is not three numbers, there are fewer than four or no faces."""
    lo, hi, count, faces = [math.inf] * 3, [-math.inf] * 3, 0, 0
    with open(path, encoding="utf-8", errors="replace") as handle:
        for number, line in enumerate(handle, 1):
            faces += line[:2] in ("f ", "f\t")
            if line.startswith("v "):
                try:
                    xyz = [float(v) for v in line.split()[1:4]]
                except ValueError:
                    xyz = []
                if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
                    raise ValueError(f"line {number}: {line.strip()!r} is not a vertex of three "
                                     "finite numbers")
                lo = [min(a, b) for a, b in zip(lo, xyz)]
                hi = [max(a, b) for a, b in zip(hi, xyz)]
                count += 1
    if count < 4:
        raise ValueError(
            "no mesh vertices" if not count else f"{count} mesh vertices; a mesh needs at least 4"
        )
    if not faces:
        raise ValueError(f"{count} vertices but no faces ('f' lines): the simulator cannot "
                         "build a shape from it")
    return lo, hi


def _obj_size(path: str) -> tuple[float, float, float]:
    lo, hi = obj_vertex_bounds(path)
    return tuple(b - a for a, b in zip(lo, hi))


class _Unsized(ValueError):
    """A file the simulator may load whose size cannot be read here (fatal=False), or one
    that no part of the system can use (fatal=True)."""

    def __init__(self, reason: str, fatal: bool) -> None:
        super().__init__(reason)
        self.fatal = fatal


@functools.lru_cache(maxsize=256)
def _file_extent(shape: str, path: str, scale: float) -> tuple[float, float, float] | None:
    try:
        return _read_extent(shape, path, scale)
    except _Unsized:
        return None


def _read_extent(shape: str, path: str, scale: float) -> tuple[float, float, float]:
    found = find_file(path)
    if found is None:
        raise _Unsized(f"file {path!r} not found (looked as given and in pybullet_data)", True)
    if shape == "mesh":
        try:
            return tuple(scale * v for v in _obj_size(found))
        except OSError as exc:
            raise _Unsized(f"cannot read file {found!r}: {exc.strerror or exc}", True) from None
        except ValueError as exc:
            raise _Unsized(f"file {found!r}: {exc}", True) from None
    import xml.etree.ElementTree as ET

    try:
        geometry = ET.parse(found).getroot().find("link/collision/geometry")
    except OSError as exc:
        raise _Unsized(f"cannot read file {found!r}: {exc.strerror or exc}", True) from None
    except ET.ParseError as exc:
        raise _Unsized(f"file {found!r} is not a URDF (XML: {exc})", True) from None
    if geometry is None or len(geometry) == 0:
        raise _Unsized(f"URDF {found!r} has no link/collision/geometry to size it by", False)
    node = geometry[0]
    try:
        if node.tag == "mesh":
            name = node.get("filename", "")
            mesh = find_file(os.path.join(os.path.dirname(found), name))
            factors = [float(v) for v in node.get("scale", "1 1 1").split()]
            if mesh is None or not mesh.lower().endswith(".obj") or len(factors) != 3:
                raise _Unsized(f"URDF {found!r}: its collision mesh {name!r} is not an OBJ file "
                               "beside it", False)
            size = _obj_size(mesh)
            return tuple(scale * f * v for f, v in zip(factors, size))
        if node.tag == "box":
            return tuple(scale * float(v) for v in node.get("size", "").split()[:3])
        if node.tag == "sphere":
            return (2 * scale * float(node.get("radius")),) * 3
        if node.tag == "cylinder":
            d = 2 * scale * float(node.get("radius"))
            return (d, d, scale * float(node.get("length")))
    except (OSError, TypeError, ValueError) as exc:
        raise _Unsized(f"URDF {found!r}: its collision {node.tag} cannot be sized ({exc})",
                       False) from None
    raise _Unsized(f"URDF {found!r}: its collision geometry is a {node.tag}", False)


def _shown(value: float, low: float, high: float, digits: int = 6) -> str:
    """`value` to `digits` significant digits (6: as `:g` shows a number typed in), or as
    many more as it takes not to look inside low..high (1000.0001 is not "1000", outside
    0.1..1000)."""
    for n in range(digits, 18):
        text = f"{value:.{n}g}"
        if not low <= float(text) <= high:
            return text
    return repr(value)


def check_size(spec: ObjectSpec, extent) -> None:
    """ObjectSpecError unless the object's largest side is one a hand can hold at all
    (MIN_SIZE_M..MAX_SIZE_M, as for a primitive's sizes); a file's scale is easy to get wrong."""
    largest = max(float(v) for v in extent)
    if not MIN_SIZE_M <= largest <= MAX_SIZE_M:
        raise ObjectSpecError(
            f"object spec {str(spec)!r}: the object is "
            f"{_shown(largest, MIN_SIZE_M, MAX_SIZE_M, digits=3)} m across at scale "
            f"{spec.scale:g}; its largest side must be within {MIN_SIZE_M:g}..{MAX_SIZE_M:g} m "
            "(change @SCALE)"
        )


def read_file_size(
    spec: ObjectSpec, checked: bool = True
) -> tuple[tuple[float, float, float] | None, str | None]:
    """A mesh's or URDF's size from its file, and why it could not be read (None when it
    was). ObjectSpecError when the file is missing, unreadable or not what it says, or
    (`checked`) the size is not one a hand can hold; a URDF whose collision geometry cannot
    be sized here (the simulator can still load it) gives (None, reason). The simulator
    passes checked=False: it checks the loaded body's bounds, every link included."""
    try:
        extent = _read_extent(spec.shape, spec.path or "", spec.scale)
    except _Unsized as exc:
        if exc.fatal:
            raise ObjectSpecError(f"object spec {str(spec)!r}: {exc}") from None
        return None, str(exc)
    if checked:
        check_size(spec, extent)
    return extent, None


def grasp_type(spec: ObjectSpec) -> str:
    """The spec's grasp, else the one people use for its size: the pads of thumb and index
    for what is under 2.5 cm across, three pads up to 4 cm, a wrap for anything bigger; a
    flat box (thinner than it is wide) on its side."""
    if spec.grasp:
        return spec.grasp
    width = 2 * spec.half_width
    if spec.shape == "box" and spec.size[2] < 0.5 * min(spec.size[0], spec.size[1]):
        return "lateral"
    if width < 0.025:
        return "pinch"
    if width < 0.04:
        return "tripod"
    return "power"


def format_spec(spec: ObjectSpec) -> str:
    if spec.shape in ("mesh", "urdf"):
        body = f"{spec.shape}:{spec.path}@{spec.scale:g}"
    else:
        body = f"{spec.shape}:" + "x".join(f"{s:g}" for s in spec.size)
    if spec.mass != DEFAULT_MASS_KG:
        body += f",mass={spec.mass:g}"
    if spec.friction != DEFAULT_FRICTION:
        body += f",friction={spec.friction:g}"
    if spec.break_n is not None:
        body += f",break={spec.break_n:g}"
    if spec.grasp:
        body += f",grasp={spec.grasp}"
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
    if ":" not in spec or ("," in spec and spec.index(",") < spec.index(":")):
        return _from_catalogue(spec, text)  # `egg,grasp=pinch`; a ':' in an option is its own
    shape, rest = spec.split(":", 1)
    shape = shape.strip().lower()
    if shape not in SHAPES:
        raise ObjectSpecError(
            f"object spec {text!r}: unknown shape {shape!r}; use one of {', '.join(SHAPES)}"
        )
    body, *options = rest.split(",")
    extras = _options(options, text)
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
            f"({_SIZE_NAMES[_SIZE_COUNT[shape]]}), got {body!r}"
        )
    size = tuple(_number(p, "size", text) for p in parts)
    for s in size:
        if not MIN_SIZE_M <= s <= MAX_SIZE_M:
            raise ObjectSpecError(
                f"object spec {text!r}: size {_shown(s, MIN_SIZE_M, MAX_SIZE_M)} m is outside "
                f"{MIN_SIZE_M:g}..{MAX_SIZE_M:g} m"
            )
    return ObjectSpec(shape, size, text=spec, **extras)


_OPTION_FIELDS = {"mass": "mass", "friction": "friction", "break": "break_n", "grasp": "grasp"}


def _options(options: list[str], text: str) -> dict:
    """`mass=KG`, `friction=MU`, `break=N`, `grasp=TYPE` as ObjectSpec fields."""
    extras: dict = {}
    for option in options:
        key, sep, value = option.partition("=")
        key = key.strip().lower()
        if not sep or key not in _OPTION_FIELDS:
            sizes = " (sizes are joined by x, as in cylinder:0.025x0.06)" if is_number(key) else ""
            raise ObjectSpecError(
                f"object spec {text!r}: unknown option {option!r}; "
                f"use mass=KG, friction=MU, break=N or grasp=TYPE{sizes}"
            )
        value = value.strip()
        if _OPTION_FIELDS[key] in extras:
            raise ObjectSpecError(f"object spec {text!r}: {key} is given twice")
        if key == "grasp":
            if value.lower() not in GRASP_TYPES:
                raise ObjectSpecError(
                    f"object spec {text!r}: grasp {value!r} is not one of {', '.join(GRASP_TYPES)}"
                )
            extras["grasp"] = value.lower()
        else:
            number = _number(value, key, text)
            low, high, unit = OPTION_RANGES[key]
            if not low <= number <= high:
                raise ObjectSpecError(
                    f"object spec {text!r}: {key} {_shown(number, low, high)}"
                    f"{' ' + unit if unit else ''} is "
                    f"outside {low:g}..{high:g}{' ' + unit if unit else ''}"
                )
            extras[_OPTION_FIELDS[key]] = number
    return extras


def _from_catalogue(spec: str, text: str) -> ObjectSpec:
    name, *options = spec.split(",")
    name = name.strip().lower()
    known = catalogue()
    if name not in known:
        raise ObjectSpecError(
            f"object spec {text!r}: expected SHAPE:SIZE with SHAPE one of {', '.join(SHAPES)}, "
            f"or a catalogue object ({', '.join(sorted(known))}; `coda sim objects` lists them)"
        )
    return replace(known[name], text=spec, **_options(options, text))


@functools.cache
def catalogue() -> dict[str, ObjectSpec]:
    """The everyday objects of shared/catalogue.toml by name, each a full ObjectSpec."""
    return {name: spec for name, (spec, _) in catalogue_entries().items()}


@functools.cache
def catalogue_entries() -> dict[str, tuple[ObjectSpec, dict]]:
    """Name -> (spec, the entry's table: source notes, split) from the catalogue file."""
    with open(CATALOGUE_FILE, "rb") as handle:
        data = tomllib.load(handle)
    out = {}
    for name, entry in data.get("object", {}).items():
        where = f"{CATALOGUE_FILE.name} [object.{name}]"
        try:
            base = parse_object_spec(entry["spec"])
        except (KeyError, ObjectSpecError) as exc:
            raise ObjectSpecError(f"{where}: {exc}") from None
        fields = {
            "mass": float(entry["mass_kg"]),
            "friction": float(entry["friction"]),
            "break_n": float(entry["break_n"]) if entry.get("break_n") else None,
            "grasp": entry["grasp"],
        }
        if fields["grasp"] not in GRASP_TYPES:
            raise ObjectSpecError(f"{where}: grasp {fields['grasp']!r} is not a grasp type")
        spec = replace(base, name=name, text=name, **fields)
        out[name] = (spec, dict(entry))
    return out
