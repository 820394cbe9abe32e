"""The grasp MDP's public names, gathered from the modules that hold them (a re-export).

The trainer is split by part (docs/sarsa.md):

* services/trainer/handmodel.py: the hinge hand model and its fit from grasp trials;
* services/trainer/config.py: GraspConfig, its rule groups, `ablate`, RULE_GROUPS;
* services/trainer/goals.py: which antibody, as the hand sensed it, reconciled with the model;
* services/trainer/policy.py: state, shield, run-time rules, GraspPolicy and its message;
* services/trainer/training.py: SARSA / Q-learning on the model, `train_on_repertoire`;
* services/trainer/execute.py: the one closed loop over the `Hand` protocol, and `grasp`.

Import from those modules in new code; these names stay for the code that uses them
(`coda bench grasp` imports train_on_repertoire from here).
"""

from __future__ import annotations

from .config import (
    ALGORITHMS,
    RULE_GROUPS,
    GraspConfig,
    ablate,
    enabled_rules,
)
from .goals import GoalSpec, choose_goal, make_goal_spec, sensed_goal, wrapped_fingers
from .handmodel import (
    DEFAULT_COMPLIANCE,
    DEFAULT_CONTACT_DEG,
    DEFAULT_STIFFNESS_N_PER_DEG,
    FingerModel,
    FitConfig,
    HandModel,
    fit_hand_model,
    trial_rows,
)
from .policy import (
    ACTION_NAMES,
    SCHEMA,
    VERSION,
    GraspPolicy,
    _discretise,
    _pushed_floor,
    _reached,
    _remember,
    _shield,
)
from .training import TaskReward, default_task_reward, train_grasp_policy, train_on_repertoire

__all__ = [
    "ACTION_NAMES", "ALGORITHMS", "DEFAULT_COMPLIANCE", "DEFAULT_CONTACT_DEG",
    "DEFAULT_STIFFNESS_N_PER_DEG", "FingerModel", "FitConfig", "GoalSpec", "GraspConfig",
    "GraspPolicy", "HandModel", "RULE_GROUPS", "SCHEMA", "TaskReward", "VERSION", "ablate",
    "choose_goal", "default_task_reward", "enabled_rules", "fit_hand_model", "make_goal_spec",
    "sensed_goal", "train_grasp_policy", "train_on_repertoire", "trial_rows",
    "wrapped_fingers", "_discretise", "_pushed_floor", "_reached", "_remember", "_shield",
]
