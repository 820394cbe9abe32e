"""Hand simulator core: a generated InMoov-style hand in pybullet, the grasp trial, a Gymnasium env.

Importing the package registers the Gymnasium id `coda/HandGrasp-v0`; the bus service around the
simulator lives elsewhere, so nothing here talks to Zenoh.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_ID = "coda/HandGrasp-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="services.hand.env:HandGraspEnv")

__all__ = ["ENV_ID"]
