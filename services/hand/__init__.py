"""Hand simulator core: a generated InMoov-style hand in pybullet, the grasp trial, a Gymnasium env.

Importing the package registers the Gymnasium id `coda/HandGrasp-v0` (so does `import coda`,
and the `gymnasium.envs` entry point calls `register_envs`); the bus service around the
simulator lives elsewhere, so nothing here talks to Zenoh.
"""

from __future__ import annotations

ENV_ID = "coda/HandGrasp-v0"
MAX_EPISODE_STEPS = 40  # the registration's TimeLimit: 40 actions of 25 ms


def register_envs() -> None:
    """Register `coda/HandGrasp-v0` with Gymnasium (once; later calls do nothing)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(
            id=ENV_ID,
            entry_point="services.hand.env:make_hand_grasp_env",
            max_episode_steps=MAX_EPISODE_STEPS,
        )


register_envs()

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "register_envs"]
