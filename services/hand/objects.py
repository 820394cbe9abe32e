"""Build an `ObjectSpec` (shared/objects.py) as a pybullet body.

Primitive shapes are made from pybullet geometry (the hexagonal prism from its 12 vertices as a
convex hull); `mesh:` and `urdf:` paths are used as given, else looked up in pybullet_data so its
real test objects (the duck, the teddy, ...) work by name. A missing or unreadable file is an
`ObjectSpecError` naming the file, never a pybullet crash later in a trial.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np

from services.hand.quiet import import_pybullet_quietly
from shared.objects import (
    ObjectSpec,
    ObjectSpecError,
    check_size,
    find_file,
    obj_vertex_bounds,
    parse_object_spec,
    read_file_size,
)

p = import_pybullet_quietly()

OBJECT_RGBA = (0.25, 0.5, 0.9, 1.0)


def as_spec(obj: ObjectSpec | str) -> ObjectSpec:
    """Accept a spec or its text."""
    return obj if isinstance(obj, ObjectSpec) else parse_object_spec(obj)


_ROOTS: list[str] | None = None  # with restrict_object_files: where mesh/urdf files may lie


def restrict_object_files(roots: list[str] | None) -> None:
    """Let mesh: and urdf: specs name only files under these directories and pybullet_data
    (None: anywhere). A hand that anyone on the bus may ask for trials must not open, or say
    whether there is, any file of its host (`coda up --secure` sets DATA_DIR/objects)."""
    global _ROOTS
    _ROOTS = None if roots is None else [os.path.realpath(r) for r in roots]


def _find_within(path: str) -> str | None:
    """Under restrict_object_files: an absolute path must lie in a root, a relative one is
    looked up in each root, then pybullet_data; the file itself, symlinks and `..` resolved,
    must be inside. ObjectSpecError (saying nothing of the file) for an absolute path outside."""
    import pybullet_data

    roots = [*(_ROOTS or []), os.path.realpath(pybullet_data.getDataPath())]
    candidates = [path] if os.path.isabs(path) else [os.path.join(r, path) for r in roots]
    inside_any = False
    for candidate in candidates:
        real = os.path.realpath(candidate)
        if any(real == r or real.startswith(r + os.sep) for r in roots):
            inside_any = True
            if os.path.isfile(real):
                return real
    if not inside_any:
        raise ObjectSpecError(
            f"file {path!r}: this hand opens files only under {', '.join(roots)}"
        )
    return None


def resolve_path(spec: ObjectSpec) -> str:
    """The file a mesh/urdf spec names: as given, else relative to pybullet_data (with
    restrict_object_files, only inside its directories)."""
    path = spec.path or ""
    if _ROOTS is not None:
        try:
            found = _find_within(path)
        except ObjectSpecError as exc:
            raise ObjectSpecError(f"object spec {str(spec)!r}: {exc}") from None
        if found is None:
            raise ObjectSpecError(
                f"object spec {str(spec)!r}: file {path!r} not found under "
                f"{', '.join(_ROOTS)} or pybullet_data"
            )
        return found
    found = find_file(path)
    if found is None:
        raise ObjectSpecError(
            f"object spec {str(spec)!r}: file {path!r} not found (looked as given and in "
            "pybullet_data)"
        )
    if not os.access(found, os.R_OK):
        raise ObjectSpecError(f"object spec {str(spec)!r}: cannot read file {found!r}")
    return found


def hexprism_mesh(circumradius: float, height: float) -> tuple[list, list]:
    """Vertices and triangle indices of a hexagonal prism centred on the origin.

    Vertices at 30 + 60k degrees put flat faces at +-x, where the thumb and fingers meet it.
    """
    ring = [math.radians(30 + 60 * k) for k in range(6)]
    verts = [
        [circumradius * math.cos(a), circumradius * math.sin(a), z]
        for z in (-height / 2, height / 2)
        for a in ring
    ]
    tris = []
    for k in range(6):
        a, b = k, (k + 1) % 6
        tris += [a, b, 6 + b, a, 6 + b, 6 + a]  # side
    for k in range(1, 5):
        tris += [0, k + 1, k]  # bottom
        tris += [6, 6 + k, 6 + k + 1]  # top
    return verts, tris


def _obj_centre(path: str, spec: ObjectSpec) -> list[float]:
    """Centre of the OBJ's vertex bounds; meshes are often modelled far from their origin."""
    try:
        lo, hi = obj_vertex_bounds(path)
    except OSError as exc:
        raise ObjectSpecError(
            f"object spec {str(spec)!r}: cannot read file {path!r}: {exc}"
        ) from None
    except ValueError as exc:
        raise ObjectSpecError(f"object spec {str(spec)!r}: file {path!r}: {exc}") from None
    return [(a + b) / 2 for a, b in zip(lo, hi)]


def _shapes(spec: ObjectSpec, client: int) -> tuple[int, int]:
    rgba = list(OBJECT_RGBA)
    if spec.shape in ("cube", "box"):
        half = [spec.size[0] / 2] * 3 if spec.shape == "cube" else [s / 2 for s in spec.size]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=client
        )
    elif spec.shape == "sphere":
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=spec.size[0], physicsClientId=client)
        vis = p.createVisualShape(
            p.GEOM_SPHERE, radius=spec.size[0], rgbaColor=rgba, physicsClientId=client
        )
    elif spec.shape == "cylinder":
        radius, height = spec.size
        col = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=client
        )
        vis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=rgba, physicsClientId=client
        )
    elif spec.shape == "hexprism":
        verts, tris = hexprism_mesh(*spec.size)
        col = p.createCollisionShape(p.GEOM_MESH, vertices=verts, physicsClientId=client)
        vis = p.createVisualShape(
            p.GEOM_MESH, vertices=verts, indices=tris, rgbaColor=rgba, physicsClientId=client
        )
    elif spec.shape == "mesh":
        path = resolve_path(spec)
        # centre the mesh on the body origin so its mass centre sits mid-shape
        shift = [-spec.scale * v for v in _obj_centre(path, spec)]
        scale = [spec.scale] * 3
        try:
            col = p.createCollisionShape(
                p.GEOM_MESH,
                fileName=path,
                meshScale=scale,
                collisionFramePosition=shift,
                physicsClientId=client,
            )
            vis = p.createVisualShape(
                p.GEOM_MESH,
                fileName=path,
                meshScale=scale,
                visualFramePosition=shift,
                rgbaColor=rgba,
                physicsClientId=client,
            )
        except p.error as exc:
            raise ObjectSpecError(
                f"object spec {str(spec)!r}: cannot load mesh {path!r}: {exc}"
            ) from exc
    else:
        raise ObjectSpecError(f"object spec {str(spec)!r}: shape {spec.shape!r} is not a primitive")
    if col < 0:
        raise ObjectSpecError(f"object spec {str(spec)!r}: pybullet could not build the shape")
    return col, vis


def load_object(
    spec: ObjectSpec | str,
    client: int,
    friction: float | None = None,
    rolling_friction: float = 1e-4,
    spinning_friction: float = 1e-3,
) -> int:
    """Create the object's body (at the origin, unplaced) and return its body id."""
    spec = as_spec(spec)
    if spec.shape == "urdf":
        path = resolve_path(spec)
        # not XML: say so here, before pybullet prints its parser's error (the size is
        # checked below, on the loaded body's bounds)
        read_file_size(replace(spec, path=path), checked=False)  # the file resolved above
        try:
            body = p.loadURDF(path, globalScaling=spec.scale, physicsClientId=client)
        except p.error as exc:
            raise ObjectSpecError(
                f"object spec {str(spec)!r}: cannot load URDF {path!r}: {exc}"
            ) from None
        p.changeDynamics(body, -1, mass=spec.mass, physicsClientId=client)
    else:
        col, vis = _shapes(spec, client)
        body = p.createMultiBody(spec.mass, col, vis, physicsClientId=client)
    lo, hi = (np.array(v) for v in p.getAABB(body, physicsClientId=client))
    if not np.all(np.isfinite(hi - lo)) or np.min(hi - lo) <= 1e-6:
        raise ObjectSpecError(f"object spec {str(spec)!r}: the loaded object has no extent")
    if spec.shape in ("mesh", "urdf"):
        check_size(spec, hi - lo)
    mu = spec.friction if friction is None else friction
    for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
        p.changeDynamics(
            body,
            link,
            lateralFriction=mu,
            rollingFriction=rolling_friction,
            spinningFriction=spinning_friction,
            physicsClientId=client,
        )
    return body


def aabb(body: int, client: int) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of a whole body (all links)."""
    lo, hi = (np.array(v) for v in p.getAABB(body, -1, physicsClientId=client))
    for link in range(p.getNumJoints(body, physicsClientId=client)):
        llo, lhi = p.getAABB(body, link, physicsClientId=client)
        lo, hi = np.minimum(lo, llo), np.maximum(hi, lhi)
    return lo, hi
