"""The trainer's settings: the grasp MDP, its training, and every rule on top of the tables.

`GraspConfig` holds the MDP (tolerances, bins, moves, reward, training jitter), the TD
parameters (`td`), the hand-model fit (`fit`) and one group per rule. Each rule group has
`enabled` and its own documented fields; `ablate(config, names)` switches groups off by name
(RULE_GROUPS lists them), and never a sentinel value. Every field is reachable from the
trainer's command line as `--grasp.<group>.<field> VALUE` and from `--config FILE`
(shared/runner.py, docs/sarsa.md *Settings*). docs/sarsa.md says what each rule does, why,
and what it measured.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from typing import Any

import numpy as np

from .handmodel import FitConfig
from .td import ALGORITHMS, TDConfig

__all__ = [
    "ALGORITHMS", "RULE_GROUPS", "BalanceRule", "ContactEstimateRule", "CycleDampingRule",
    "FitConfig", "GoalCapsRule", "GraspConfig", "GripRule", "PreshapeRule", "PushFloorRule",
    "SensedGoalRule", "ShieldRule", "SqueezeRule", "TDConfig", "WrapRule", "ablate",
]

N_ACTIONS = 6  # open/close by a big, a mid and a fine step


def _at_least(group: str, obj: Any, names: tuple[str, ...], lo: float = 0.0,
              strict: bool = False) -> None:
    for name in names:
        v = getattr(obj, name)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (
            v > lo if strict else v >= lo)
        if not ok:
            raise ValueError(f"{group}.{name} must be a finite number {'>' if strict else '>='} "
                             f"{lo:g}, got {v!r}")


def _whole(group: str, obj: Any, names: tuple[str, ...], lo: int) -> None:
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{group}.{name} must be a whole number >= {lo}, got {v!r}")


def _flag(group: str, obj: Any, name: str = "enabled") -> None:
    if not isinstance(getattr(obj, name), bool):
        raise ValueError(f"{group}.{name} must be true or false, got {getattr(obj, name)!r}")


@dataclass(frozen=True)
class SensedGoalRule:
    """sensed_goal: train toward the median flex and force the hand *sensed* on the antibody's
    passed trials (its first trial and passed confirmations), not the commanded antibody (the
    servo overshoots a force limit; the object, not the command, sets the flex). Off: the
    antibody as commanded."""

    enabled: bool = True

    def __post_init__(self) -> None:
        _flag("sensed_goal", self)


@dataclass(frozen=True)
class WrapRule:
    """wrap: do not train on a grasp that wrapped fingers round the object. A force-goal
    finger is wrapped when its sensed flex lies more than gap_deg beyond where the fitted hinge
    says a finger pressing with that force settles; a best antibody with more than
    allowed_fingers wrapped fingers gives way to the passed antibody of highest expected reward
    that does not wrap. Off: always the evaluator's best. `with_grip`: the rule also chooses
    while rule `grip` is on. The wrapped fit it guards against misleads the per-finger
    tables, which the grasp does not use then: the grip closes to the antibody under its own
    force limits, so switching gives up the evaluator's best (often its most confirmed) for
    nothing the grip needs. Off since the dev split with all four people (docs/RESULTS.md,
    *paired-dev-wrap-with-grip*)."""

    enabled: bool = True
    gap_deg: float = 10.0
    allowed_fingers: int = 1
    with_grip: bool = False

    def __post_init__(self) -> None:
        _flag("wrap", self)
        _flag("wrap", self, "with_grip")
        _at_least("wrap", self, ("gap_deg",))
        if isinstance(self.allowed_fingers, bool) or not isinstance(self.allowed_fingers, int) \
                or not 0 <= self.allowed_fingers <= 5:
            raise ValueError(f"wrap.allowed_fingers must be a whole number 0..5, got "
                             f"{self.allowed_fingers!r}")


@dataclass(frozen=True)
class GoalCapsRule:
    """goal_caps: cap each goal force at safe - damage_margin_n (safe = safe_fraction x the
    damage threshold: the goal band stays clear of damage) and at what the servo range can
    produce on most hands trained on (the model softened by reach_jitter_fraction of the
    stiffness jitter, its contact delayed by that fraction of the contact jitter). Off: the
    goal force as sensed (the shield still keeps the force below safe)."""

    enabled: bool = True
    damage_margin_n: float = 1.0
    reach_jitter_fraction: float = 0.5

    def __post_init__(self) -> None:
        _flag("goal_caps", self)
        _at_least("goal_caps", self, ("damage_margin_n", "reach_jitter_fraction"))
        if self.reach_jitter_fraction > 1.0:
            raise ValueError(f"goal_caps.reach_jitter_fraction must be <= 1, got "
                             f"{self.reach_jitter_fraction}")


@dataclass(frozen=True)
class BalanceRule:
    """balance: the thumb presses against the four fingers and cannot build more force than
    they push back, so its goal force is capped at fraction x the sum of the touching fingers'
    goal forces (above it the thumb rolls or slides the object). Off by default since the
    object-physics world: on dev it lowered the thumb's hold below what a heavy object needs
    (docs/RESULTS.md, *grasp-dev-ablate-balance*)."""

    enabled: bool = False
    fraction: float = 0.8

    def __post_init__(self) -> None:
        _flag("balance", self)
        _at_least("balance", self, ("fraction",), strict=True)


@dataclass(frozen=True)
class ContactEstimateRule:
    """contact_estimate: read a force-goal finger's flex relative to where the sensors place
    the object (the touching flex less the model's creep; never below a free finger's flex),
    in training and in execution, so the state is one the hinge model produces whatever the
    real contact angle. Off: relative to the fitted contact angle (the first design)."""

    enabled: bool = True

    def __post_init__(self) -> None:
        _flag("contact_estimate", self)


@dataclass(frozen=True)
class PushFloorRule:
    """push_floor: in execution a touching finger below the safe force never opens more than
    margin_deg below its own flex (pressed open by the object, opening only lets it go).
    Training never meets that state. Off: the table's move as it is."""

    enabled: bool = True
    margin_deg: float = 4.0

    def __post_init__(self) -> None:
        _flag("push_floor", self)
        _at_least("push_floor", self, ("margin_deg",))


@dataclass(frozen=True)
class CycleDampingRule:
    """cycle_damping: a finger that re-enters a state it left earlier in the grasp moves one
    size smaller from then on (big -> mid -> fine), same direction; ends overshoot cycles of a
    memoryless table on one particular hand. Off: the table's move size always."""

    enabled: bool = True

    def __post_init__(self) -> None:
        _flag("cycle_damping", self)


@dataclass(frozen=True)
class SqueezeRule:
    """squeeze: after the closed loop, before the hold, close each contact finger still more
    than below_n under its goal force by its fine move, with the goal forces as the servo's
    force limits, for at most `steps` commands; a finger whose force drops by more than
    slip_drop_n (it slid) or whose flex advances more than give_way_deg beyond its servo's move
    (the object moved) is left where it is. Off: hold where the loop stopped."""

    enabled: bool = True
    below_n: float = 0.25
    steps: int = 8
    slip_drop_n: float = 0.05
    give_way_deg: float = 0.5

    def __post_init__(self) -> None:
        _flag("squeeze", self)
        _at_least("squeeze", self, ("below_n", "slip_drop_n", "give_way_deg", "steps"))
        if isinstance(self.steps, bool) or not isinstance(self.steps, int):
            raise ValueError(f"squeeze.steps must be a whole number, got {self.steps!r}")


@dataclass(frozen=True)
class ShieldRule:
    """shield: cap every closing move so that, with the model's stiffness inflated by
    stiffness_margin, one step cannot push the force past safe (safe_fraction x the damage
    threshold); `enabled` in execution, `in_training` during learning (safe exploration).
    Off: nothing but the table keeps the force down."""

    enabled: bool = True
    in_training: bool = True
    stiffness_margin: float = 0.5

    def __post_init__(self) -> None:
        _flag("shield", self)
        _flag("shield", self, "in_training")
        _at_least("shield", self, ("stiffness_margin",))


@dataclass(frozen=True)
class PreshapeRule:
    """preshape: the closed loop's first command is the chosen antibody itself, under its own
    force limits (one force-limited closure, as the evaluator's trial commands it), and the
    loop goes on from the flex the hand then senses. From the open hand, the loop's stepwise
    position moves push a light or heavy object away from where the antibody's trial held it.
    Off: the loop starts from the open hand."""

    enabled: bool = False

    def __post_init__(self) -> None:
        _flag("preshape", self)


@dataclass(frozen=True)
class GripRule:
    """grip: a second SARSA table, learnt from grasp episodes on the hand itself (issue 16):
    the hand closes to the chosen antibody under its own force limits (one force-limited
    closure, as the evaluator's trial), then the table adjusts the grip (hold, tighten,
    loosen, thumb up, thumb down; at most max_adjust moves) from a state the per-finger
    tables cannot see: how many fingers touch, the total force against the antibody's, the
    thumb-fingers balance against the antibody's, and slip (a contact force falling). "hold"
    lifts and shakes (the disturbance test): held +w_hold, dropped -w_drop, slip -w_slip x
    slip/limit, broken -w_break, hand damage -w_damage, and w_sim x (similarity of the final
    force limits to the antibody's - 1), the chapter's pull toward the best antibody; every
    move costs step_cost. Q starts with "hold" at prior_hold (one visit's worth) and the
    evaluator's trials averaged in (each a one-step episode that held, or not, at its own
    state), then learns from `episodes` episodes at placements of their own, exploring
    epsilon-greedily (epsilon x epsilon_decay per episode), with step size 1 / visits of the
    state and move (a sample average) floored at mu, and discount gamma. Episodes go in
    batches of `batch`, each acting on Q as it stood at its batch's start, so that a batch
    runs at once on several hands (grip.train_grip); 1: one episode after another. No
    episodes run when the chosen antibody held on every one of at least `skip_if_held`
    placements in the evaluator's trials (its first and its confirmations): the table is
    then what those trials taught it; 0 always runs them. The trial budget counts the
    episodes that ran. The table sent keeps "hold" wherever a move was tried fewer than
    `min_visits` times at a state (safe policy improvement with the antibody's own grip as
    the baseline, as SPIBB does: a move that one lucky episode favoured is not taken); 0
    keeps the greedy moves as learnt. `own_prior`: "hold" starts from the chosen antibody's
    own placements alone (its first trial and its confirmations: their mean reward
    everywhere, each placement whose state is known averaged in at that state), not from
    every trial of the repertoire, whose other antibodies' failures land in the same states
    and make "hold" look worse than untried moves. `hand_written_baseline`: the baseline
    that `min_visits` falls back to is the hand-written grip's move at each state
    (grip.hand_written_moves), not "hold": where the antibody's own record is thin, the
    grip does what the hand-written one would; off, as the dev split with all four people
    chose (docs/RESULTS.md, *paired-dev-hand-written-baseline*). `check_returns`: a move
    stays in the table sent only where the mean return seen after taking it at a state
    beats holding there (grip.check_returns): SARSA's value of a move bootstraps from the
    next state's prior; not made with `hand_written_baseline`, whose baseline is not hold;
    on since the dev split with all four people and the probe split (docs/RESULTS.md,
    *paired-dev-check-returns*). `compare`: of the episodes, up to this many first command
    the chosen antibody and the next `compare_candidates` - 1 passing antibodies by their own
    record directly, at the same placements (grip.compare_antibodies); the grip switches to
    a challenger only where the Beta posterior of its hold rate (its evaluator placements and
    these) beats the chosen's with probability >= `compare_confidence`, and the remaining
    episodes train the table on the antibody kept; 0: off. `own_prior` on and
    `min_visits` 3 since the dev split with all four people (docs/RESULTS.md,
    *paired-dev-own-prior*, *paired-dev-min-visits*). The rule is on since it was tried on
    the dev split (docs/RESULTS.md, *paired-dev-grip*); off: the per-finger loop alone."""

    enabled: bool = True
    episodes: int = 12
    batch: int = 2
    skip_if_held: int = 7
    max_adjust: int = 3
    step_fraction: float = 0.3
    close_deg: float = 4.0
    closure_commands: int = 7
    adjust_commands: int = 3
    level_edges: tuple[float, ...] = (0.6, 0.85, 1.2, 1.6)
    balance_edges: tuple[float, ...] = (0.6, 1.6)
    slip_drop_n: float = 0.15
    w_hold: float = 1.0
    w_drop: float = 1.0
    w_slip: float = 0.3
    w_break: float = 3.0
    w_damage: float = 3.0
    w_sim: float = 0.2
    sigma_force_n: float = 2.0
    step_cost: float = 0.02
    prior_hold: float = 0.2
    mu: float = 0.1
    gamma: float = 0.9
    epsilon: float = 0.3
    epsilon_decay: float = 0.85
    min_visits: int = 3
    own_prior: bool = True
    hand_written_baseline: bool = False
    check_returns: bool = True
    compare: int = 0
    compare_candidates: int = 3
    compare_confidence: float = 0.9

    def __post_init__(self) -> None:
        _flag("grip", self)
        _flag("grip", self, "own_prior")
        _flag("grip", self, "hand_written_baseline")
        _flag("grip", self, "check_returns")
        _at_least("grip", self, ("step_fraction", "close_deg", "slip_drop_n", "w_hold",
                                 "w_drop", "w_slip", "w_break", "w_damage", "w_sim",
                                 "step_cost", "epsilon"))
        _at_least("grip", self, ("sigma_force_n", "mu"), strict=True)
        if not (isinstance(self.prior_hold, (int, float)) and math.isfinite(self.prior_hold)):
            raise ValueError(f"grip.prior_hold must be a finite number, got {self.prior_hold!r}")
        _whole("grip", self, ("episodes", "max_adjust", "skip_if_held", "min_visits",
                              "compare"), 0)
        _whole("grip", self, ("closure_commands", "adjust_commands", "batch",
                              "compare_candidates"), 1)
        if not 0.5 <= self.compare_confidence < 1:  # a posterior probability worth a switch
            raise ValueError(f"grip.compare_confidence must be in [0.5, 1), got "
                             f"{self.compare_confidence!r}")
        if not 0 < self.step_fraction < 1:
            raise ValueError(f"grip.step_fraction must be in (0, 1), got {self.step_fraction!r}")
        for name in ("gamma", "epsilon", "epsilon_decay"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"grip.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if self.mu > 1:
            raise ValueError(f"grip.mu must be in (0, 1], got {self.mu!r}")
        for name in ("level_edges", "balance_edges"):
            edges = np.asarray(getattr(self, name), dtype=np.float64)
            if edges.ndim != 1 or len(edges) < 1 or np.any(np.diff(edges) <= 0) or edges[0] <= 0:
                raise ValueError(f"grip.{name} must be positive and strictly increasing, got "
                                 f"{getattr(self, name)!r}")


RULES: dict[str, type] = {
    "sensed_goal": SensedGoalRule,
    "wrap": WrapRule,
    "goal_caps": GoalCapsRule,
    "balance": BalanceRule,
    "contact_estimate": ContactEstimateRule,
    "push_floor": PushFloorRule,
    "cycle_damping": CycleDampingRule,
    "squeeze": SqueezeRule,
    "shield": ShieldRule,
    "preshape": PreshapeRule,
    "grip": GripRule,
}
RULE_GROUPS: tuple[str, ...] = tuple(RULES)


def _td_default() -> TDConfig:
    return TDConfig(mu=0.3, mu_decay=0.9997, mu_min=0.05, gamma=0.95, epsilon=0.2,
                    epsilon_decay=0.99962, epsilon_min=0.02, episodes=6000, max_steps=60)


@dataclass(frozen=True)
class GraspConfig:
    """Everything that shapes the grasp MDP, its training and the rules on top of it.

    Goal tolerance: a contact finger is at its goal when it touches (force >= touch_force_n)
    and |force - goal force| <= tol_force_n; a free finger when it does not touch and
    |flex - goal angle| <= tol_angle_deg. State bins per finger: flex at `flex_edges_deg`
    around the goal flex (for a force goal read relative to the contact estimate, rule
    `contact_estimate`); force: free (< touch_force_n), then at `force_edges_n` around the goal
    force (a free finger's goal uses free_force_edges_n instead), and near damage
    (>= safe_fraction * D); and whether the finger has touched since reset. Moves:
    +-big_step_deg, +-mid (the step that adds mid_force_n, at most mid_force_fraction of the
    goal force, on the model), +-fine (adds fine_force_n, within fine_step_bounds_deg; the
    upper bound for angle goals). An angle goal is kept free_margin_deg short of contact.
    Reward per finger and step: w_sim * (similarity - 1) + w_task * (task - task at goal)
    - step_cost, + goal_bonus on reaching the goal (episode end), - damage_penalty (episode
    end) past the damage threshold, with
    similarity = exp(-((flex - goal flex)/sigma_a)^2/2 - ((force - goal force)/sigma_f)^2/2).
    Training: `parallel` lanes per finger, each episode on a hand with the contact angle
    jittered by +-contact_jitter_deg and the stiffness by +-stiffness_jitter (relative).
    Execution: at most exec_max_steps closed-loop steps. The rule groups (RULE_GROUPS) are
    documented on their classes and in docs/sarsa.md.
    """

    tol_angle_deg: float = 3.0
    tol_force_n: float = 0.5
    touch_force_n: float = 0.3
    flex_edges_deg: tuple[float, ...] = (-30.0, -16.0, -8.0, -4.0, -1.5, 1.5, 4.0, 8.0, 16.0)
    force_edges_n: tuple[float, ...] = (-4.0, -2.0, -1.0, -0.5, 0.5, 1.0, 2.0)
    free_force_edges_n: tuple[float, ...] = (1.0, 2.0, 3.5)
    big_step_deg: float = 8.0
    mid_force_n: float = 1.2
    mid_force_fraction: float = 0.5
    fine_force_n: float = 0.4
    fine_step_bounds_deg: tuple[float, float] = (0.25, 2.0)
    free_margin_deg: float = 8.0
    safe_fraction: float = 0.9
    sigma_angle_deg: float = 10.0
    sigma_force_n: float = 1.0
    w_sim: float = 1.0
    w_task: float = 0.2
    step_cost: float = 0.05
    goal_bonus: float = 10.0
    damage_penalty: float = 50.0
    contact_jitter_deg: float = 6.0
    stiffness_jitter: float = 0.35
    parallel: int = 16
    exec_max_steps: int = 100
    sensed_goal: SensedGoalRule = field(default_factory=SensedGoalRule)
    wrap: WrapRule = field(default_factory=WrapRule)
    goal_caps: GoalCapsRule = field(default_factory=GoalCapsRule)
    balance: BalanceRule = field(default_factory=BalanceRule)
    contact_estimate: ContactEstimateRule = field(default_factory=ContactEstimateRule)
    push_floor: PushFloorRule = field(default_factory=PushFloorRule)
    cycle_damping: CycleDampingRule = field(default_factory=CycleDampingRule)
    squeeze: SqueezeRule = field(default_factory=SqueezeRule)
    shield: ShieldRule = field(default_factory=ShieldRule)
    preshape: PreshapeRule = field(default_factory=PreshapeRule)
    grip: GripRule = field(default_factory=GripRule)
    fit: FitConfig = field(default_factory=FitConfig)
    td: TDConfig = field(default_factory=_td_default)

    def __post_init__(self) -> None:
        _at_least("grasp", self, ("tol_angle_deg", "tol_force_n", "touch_force_n",
                                  "big_step_deg", "mid_force_n", "mid_force_fraction",
                                  "fine_force_n", "sigma_angle_deg", "sigma_force_n"),
                  strict=True)
        if not (isinstance(self.safe_fraction, (int, float)) and 0.0 < self.safe_fraction <= 1):
            raise ValueError(f"grasp.safe_fraction must be in (0, 1], got {self.safe_fraction!r}")
        for name in ("flex_edges_deg", "force_edges_n", "free_force_edges_n"):
            edges = np.asarray(getattr(self, name), dtype=np.float64)
            if edges.ndim != 1 or len(edges) < 1 or np.any(np.diff(edges) <= 0):
                raise ValueError(f"grasp.{name} must be strictly increasing, got "
                                 f"{getattr(self, name)!r}")
        lo, hi = self.fine_step_bounds_deg
        if not 0 < lo <= hi <= self.big_step_deg:
            raise ValueError("grasp.fine_step_bounds_deg must satisfy 0 < lo <= hi <= "
                             f"big_step_deg, got {self.fine_step_bounds_deg!r}")
        _at_least("grasp", self, ("step_cost", "w_task", "goal_bonus", "damage_penalty",
                                  "contact_jitter_deg", "stiffness_jitter", "free_margin_deg",
                                  "w_sim"))
        if self.stiffness_jitter >= 1.0:
            raise ValueError(f"grasp.stiffness_jitter must be < 1, got {self.stiffness_jitter}")
        _whole("grasp", self, ("parallel", "exec_max_steps"), 1)
        for name, cls in RULES.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"grasp.{name} must be a {cls.__name__}")

    @property
    def n_flex_bins(self) -> int:
        return len(self.flex_edges_deg) + 1

    @property
    def n_force_bins(self) -> int:
        """Free, the bins of force_edges_n around the goal force, near damage."""
        return len(self.force_edges_n) + 3

    @property
    def n_states(self) -> int:
        """States per finger: flex bins x force bins x touched-since-reset (no, yes)."""
        return self.n_flex_bins * self.n_force_bins * 2

    @property
    def n_actions(self) -> int:
        return N_ACTIONS

    def to_dict(self) -> dict[str, Any]:
        """Plain values: tuples as lists, groups as nested maps (`td`, `fit`, each rule)."""
        return _plain(asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GraspConfig:
        """The inverse of to_dict; also reads the flat layout of policies stored before the
        rule groups (`damp_cycles`, `balance_fraction`, `squeeze_steps`, ...)."""
        return _build(cls, _upgrade(dict(d)))


def ablate(config: GraspConfig, names, enabled: bool = False) -> GraspConfig:
    """`config` with the rule groups `names` (RULE_GROUPS; a comma-separated string or an
    iterable) switched off (on, with enabled=True: a group off by default); their other
    fields are kept. For `coda bench grasp --ablate` and `--enable`. ValueError names an
    unknown group and lists the known ones."""
    if isinstance(names, str):
        names = [n for n in names.split(",") if n.strip()]
    changes = {}
    for raw in names:
        name = raw.strip().replace("-", "_")
        if name not in RULES:
            raise ValueError(f"unknown rule group {raw!r}; known: {', '.join(RULE_GROUPS)}")
        group = getattr(config, name)
        changes[name] = replace(group, enabled=enabled, **(
            {"in_training": enabled} if name == "shield" else {}))
    return replace(config, **changes)


def enabled_rules(config: GraspConfig) -> tuple[str, ...]:
    """The rule groups switched on in `config`, in RULE_GROUPS order."""
    return tuple(n for n in RULE_GROUPS if getattr(config, n).enabled)


# the flat field names of GraspConfig before the rule groups -> (group, field)
_LEGACY = {
    "damp_cycles": ("cycle_damping", "enabled"),
    "push_margin_deg": ("push_floor", "margin_deg"),
    "balance_fraction": ("balance", "fraction"),
    "squeeze_below_n": ("squeeze", "below_n"),
    "squeeze_steps": ("squeeze", "steps"),
    "slip_drop_n": ("squeeze", "slip_drop_n"),
    "give_way_deg": ("squeeze", "give_way_deg"),
    "wrap_gap_deg": ("wrap", "gap_deg"),
    "shield_in_training": ("shield", "in_training"),
    "shield_stiffness_margin": ("shield", "stiffness_margin"),
}


def _upgrade(d: dict[str, Any]) -> dict[str, Any]:
    for old, (group, name) in _LEGACY.items():
        if old in d:
            d.setdefault(group, {})
            d[group] = dict(d[group]) | {name: d.pop(old)}
    return d


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def _build(cls: type, d: dict[str, Any]) -> Any:
    """A (nested) config dataclass from a plain map: lists back to tuples, groups recursed;
    unknown keys are an error naming them."""
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(d) - set(known))
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {', '.join(unknown)}")
    out = {}
    defaults = cls()
    for name, value in d.items():
        current = getattr(defaults, name)
        if is_dataclass(current) and isinstance(value, dict):
            value = _build(type(current), value)
        elif isinstance(current, tuple) and isinstance(value, (list, tuple)):
            value = tuple(float(v) for v in value)
        out[name] = value
    return cls(**out)
