"""Headless PNG snapshot of a grasp, with pybullet's TinyRenderer (no GPU, no display)."""

from __future__ import annotations

import os

import numpy as np
import pybullet as p

from shared.objects import ObjectSpec

from .objects import as_spec
from .sim import HandSim

VIEWS = {
    "side": (35.0, -18.0),
    "front": (0.0, -10.0),
    "below": (45.0, 15.0),
}


def render(
    sim: HandSim,
    width: int = 640,
    height: int = 480,
    yaw: float = 60.0,
    pitch: float = -20.0,
    distance: float = 0.32,
    target=None,
) -> np.ndarray:
    """An RGB (height, width, 3) uint8 image of the current scene, centred on the object."""
    c = sim.client
    if target is None:
        pos = p.getBasePositionAndOrientation(sim.object_body, physicsClientId=c)[0]
        target = [pos[0], pos[1], pos[2] + 0.03]
    view = p.computeViewMatrixFromYawPitchRoll(
        target, distance, yaw, pitch, 0, 2, physicsClientId=c
    )
    proj = p.computeProjectionMatrixFOV(45, width / height, 0.01, 3.0, physicsClientId=c)
    _, _, rgba, _, _ = p.getCameraImage(
        width,
        height,
        view,
        proj,
        renderer=p.ER_TINY_RENDERER,
        lightDirection=[0.4, -0.6, 1.0],
        shadow=0,
        physicsClientId=c,
    )
    return np.reshape(np.asarray(rgba, dtype=np.uint8), (height, width, 4))[:, :, :3]


def snapshot(
    obj: ObjectSpec | str,
    posture,
    png_path: str,
    seed: int = 0,
    lifted: bool = False,
    view: str = "side",
    sim: HandSim | None = None,
) -> str:
    """Run the trial up to the closed grasp (or through the lift) and write a PNG; returns path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    own = sim is None
    sim = sim or HandSim()
    try:
        spec = as_spec(obj)
        sim.place(spec, seed=seed)
        sim.grasp(posture)
        if lifted:
            sim.lift_test()
        yaw, pitch = VIEWS.get(view, VIEWS["side"])
        image = render(sim, yaw=yaw, pitch=pitch)
    finally:
        if own:
            sim.close()
    folder = os.path.dirname(os.path.abspath(png_path))
    os.makedirs(folder, exist_ok=True)
    plt.imsave(png_path, image)
    return png_path
