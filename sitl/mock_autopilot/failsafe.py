"""PX4's failsafe framework (pure, no I/O): which action wins among the active failsafe conditions, the
Hold delay before it (COM_FAIL_ACT_T), how each action clears, and when a user's mode change takes over.

Follows ``FailsafeBase`` in PX4's src/modules/commander/failsafe/framework.cpp (``update``,
``checkFailsafe``, ``removeAction``, ``getSelectedAction``, ``clearDelayIfNeeded``, ``modeFromAction``)
and the action tables of src/modules/commander/failsafe/failsafe.cpp (``Failsafe::fromNavDllOrRclActParam``,
``fromGfActParam``, ``fromBatteryWarningActParam``, ``fromOffboardLossActParam``, ``checkModeFallback``,
``isFailsafeIgnored``). Read to learn, not copied: PX4's start-delay bookkeeping (``updateStartDelay``)
and deferral (``deferFailsafes``) are left out; docs/px4-fidelity.md lists what differs.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field


class Action(enum.IntEnum):
    """FailsafeBase::Action, in PX4's order of severity (a larger value wins)."""

    NONE = 0
    WARN = 1
    FALLBACK_POSCTL = 2
    FALLBACK_ALTCTL = 3
    FALLBACK_STAB = 4
    HOLD = 5
    RTL = 6
    LAND = 7
    DESCEND = 8
    DISARM = 9
    TERMINATE = 10


class Clear(enum.Enum):
    """FailsafeBase::ClearCondition."""

    WHEN_CONDITION_CLEARS = "when condition clears"
    ON_MODE_CHANGE_OR_DISARM = "on mode change or disarm"
    NEVER = "never"


class Takeover(enum.IntEnum):
    """FailsafeBase::UserTakeoverAllowed, least to most restrictive."""

    ALWAYS = 0
    MODE_SWITCH_ONLY = 1
    AUTO = 2  # becomes ALWAYS with a Hold delay (COM_FAIL_ACT_T > 0.1 s), else MODE_SWITCH_ONLY
    NEVER = 3


@dataclass(frozen=True)
class Rule:
    """What one failing condition asks for (PX4's ActionOptions)."""

    action: Action
    clear: Clear = Clear.WHEN_CONDITION_CLEARS
    takeover: Takeover = Takeover.AUTO
    cause: str = ""


@dataclass
class _Entry:
    rule: Rule
    takeover: Takeover
    failing: bool = True


@dataclass(frozen=True)
class Selection:
    """The outcome of one update: the action now, the one a Hold delay postpones, and its cause."""

    action: Action = Action.NONE
    delayed: Action = Action.NONE
    cause: str = ""
    user_takeover: bool = False

    @property
    def in_failsafe(self) -> bool:
        """vehicle_status.failsafe: an action beyond a warning is being taken (or delayed)."""
        return self.action > Action.WARN


# ----- PX4's parameter -> action tables (failsafe.cpp) -------------------------------------------------
_MODE_CHANGE = Clear.ON_MODE_CHANGE_OR_DISARM
# Failsafe::fromNavDllOrRclActParam: NAV_RCL_ACT / NAV_DLL_ACT 0 Disabled, 1 Hold, 2 Return, 3 Land,
# 5 Terminate, 6 Disarm, 7 Hold without a failsafe (no action here)
_LINK_LOSS_RULES: dict[int, tuple[Action, Clear, Takeover]] = {
    1: (Action.HOLD, _MODE_CHANGE, Takeover.AUTO),
    2: (Action.RTL, _MODE_CHANGE, Takeover.AUTO),
    3: (Action.LAND, _MODE_CHANGE, Takeover.AUTO),
    5: (Action.TERMINATE, Clear.NEVER, Takeover.NEVER),
    6: (Action.DISARM, Clear.WHEN_CONDITION_CLEARS, Takeover.NEVER),
}
# Failsafe::fromGfActParam: GF_ACTION 0 None, 1 Warning, 2 Hold, 3 Return, 4 Terminate, 5 Land
GEOFENCE_CAUSE = "geofence breached"
_GEOFENCE_RULES: dict[int, Rule] = {
    0: Rule(Action.NONE, cause=GEOFENCE_CAUSE),
    1: Rule(Action.WARN, cause=GEOFENCE_CAUSE),
    2: Rule(Action.HOLD, _MODE_CHANGE, Takeover.MODE_SWITCH_ONLY, GEOFENCE_CAUSE),
    3: Rule(Action.RTL, _MODE_CHANGE, cause=GEOFENCE_CAUSE),
    4: Rule(Action.TERMINATE, Clear.NEVER, Takeover.NEVER, GEOFENCE_CAUSE),
    5: Rule(Action.LAND, _MODE_CHANGE, cause=GEOFENCE_CAUSE),
}


def rc_or_dll_loss_rule(param_value: int, cause: str) -> Rule:
    """Failsafe::fromNavDllOrRclActParam for NAV_RCL_ACT / NAV_DLL_ACT (0 and 7: no action)."""
    entry = _LINK_LOSS_RULES.get(int(param_value))
    return Rule(Action.NONE, cause=cause) if entry is None else Rule(*entry, cause)


def geofence_rule(param_value: int) -> Rule:
    """Failsafe::fromGfActParam for GF_ACTION (unknown values: a warning, as PX4's default branch)."""
    return _GEOFENCE_RULES.get(int(param_value), _GEOFENCE_RULES[1])


class BatteryWarning(enum.IntEnum):
    """battery_status_s::WARNING_*."""

    NONE = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


def battery_rule(param_value: int, warning: BatteryWarning) -> Rule:
    """Failsafe::fromBatteryWarningActParam: COM_LOW_BAT_ACT 0 Warning, 1 Return (deprecated), 2 Land,
    3 Return at the critical level and Land at the emergency level."""
    act = int(param_value)
    cause = f"battery {warning.name.lower()}"
    if warning is BatteryWarning.CRITICAL:
        action = {1: Action.RTL, 2: Action.LAND, 3: Action.RTL}.get(act, Action.WARN)
    elif warning is BatteryWarning.EMERGENCY:
        action = {1: Action.RTL, 2: Action.LAND, 3: Action.LAND}.get(act, Action.WARN)
    elif warning is BatteryWarning.LOW:
        action = Action.WARN
    else:
        action = Action.NONE
    return Rule(action, cause=cause)


OFFBOARD_LOSS_ACTIONS: dict[int, Action] = {
    0: Action.FALLBACK_POSCTL, 1: Action.FALLBACK_ALTCTL, 2: Action.FALLBACK_STAB, 3: Action.RTL,
    4: Action.LAND, 5: Action.HOLD, 6: Action.TERMINATE, 7: Action.DISARM,
}  # fmt: skip  (Failsafe::fromOffboardLossActParam, COM_OBL_RC_ACT 0..7)

MANUAL_FALLBACKS = (Action.FALLBACK_POSCTL, Action.FALLBACK_ALTCTL, Action.FALLBACK_STAB)

# LinkLossExceptionBits of COM_RCL_EXCEPT / COM_DLL_EXCEPT (failsafe.h)
EXCEPT_MISSION, EXCEPT_AUTO_MODES, EXCEPT_OFFBOARD = 1, 2, 4


def link_loss_ignored(intended_mode: str, exception_mask: int) -> bool:
    """Failsafe::isFailsafeIgnored: the COM_RCL_EXCEPT bit of the user's intended mode is set."""
    if intended_mode == "MISSION":
        return bool(exception_mask & EXCEPT_MISSION)
    if intended_mode in ("HOLD", "TAKEOFF", "LAND", "RTL"):
        return bool(exception_mask & EXCEPT_AUTO_MODES)
    if intended_mode == "OFFBOARD":
        return bool(exception_mask & EXCEPT_OFFBOARD)
    return False


# ----- the framework (framework.cpp) --------------------------------------------------------------------
DELAYABLE = frozenset({Action.FALLBACK_POSCTL, Action.FALLBACK_ALTCTL, Action.FALLBACK_STAB, Action.RTL,
                       Action.LAND, Action.DESCEND})  # fmt: skip
TAKEOVER_ACTIONS = frozenset({Action.HOLD, Action.RTL, Action.LAND, Action.DESCEND})
# getSelectedAction's fall-through when a mode cannot run: the action, the mode it needs, the next one.
FALLBACK_CHAIN: tuple[tuple[Action, str], ...] = (
    (Action.FALLBACK_POSCTL, "POSCTL"), (Action.FALLBACK_ALTCTL, "ALTCTL"), (Action.FALLBACK_STAB, "STAB"),
    (Action.HOLD, "HOLD"), (Action.RTL, "RTL"), (Action.LAND, "LAND"), (Action.DESCEND, "DESCEND"),
)  # fmt: skip


@dataclass
class FailsafeFramework:
    """PX4's failsafe state machine for one vehicle. Call :meth:`update` every tick with the rules of the
    conditions failing now (by a stable name); it returns the :class:`Selection` to fly."""

    fail_act_delay_s: Callable[[], float]  # COM_FAIL_ACT_T, read each time (it can be set at run time)
    entries: dict[str, _Entry] = field(default_factory=dict)
    delay_left_s: float = 0.0
    user_takeover: bool = False
    selected: Action = Action.NONE
    _last_armed: bool = False
    _last_intended: str | None = None

    def update(
        self,
        dt_s: float,
        armed: bool,
        intended_mode: str,
        failing: dict[str, Rule],
        mode_can_run: Callable[[str], bool],
        mode_requested: bool = False,
    ) -> Selection:
        """``failing``: name -> rule of every condition failing now (a name left out has cleared).
        ``mode_requested``: the user (GCS or RC) asked for a mode since the last update."""
        if armed != self._last_armed:  # arming or disarming
            self._remove(Clear.ON_MODE_CHANGE_OR_DISARM)
            self.user_takeover = False
        mode_requested = mode_requested or intended_mode != self._last_intended
        if mode_requested or self.user_takeover:
            self._remove(Clear.ON_MODE_CHANGE_OR_DISARM)
        self.delay_left_s = max(0.0, self.delay_left_s - dt_s)
        for name, rule in failing.items():
            self._check(name, rule)
        for name in [n for n in self.entries if n not in failing]:
            entry = self.entries[name]
            if entry.rule.clear is Clear.WHEN_CONDITION_CLEARS:
                del self.entries[name]
            else:
                entry.failing = False
        if self.selected > Action.HOLD or not mode_can_run("HOLD") or self.user_takeover:
            self.delay_left_s = 0.0  # clearDelayIfNeeded
        selection = self._select(armed, intended_mode, mode_requested, mode_can_run)
        self.user_takeover = selection.user_takeover
        self.selected = selection.action
        self._last_armed = armed
        self._last_intended = intended_mode
        return selection

    def _remove(self, clear: Clear) -> None:
        """removeActions: only entries whose condition no longer fails go (a failing one stays, and the
        user's mode wins over it through the takeover instead)."""
        for name in [n for n, e in self.entries.items() if e.rule.clear is clear and not e.failing]:
            del self.entries[name]

    def _check(self, name: str, rule: Rule) -> None:
        """checkFailsafe: find or add the entry of a failing condition."""
        entry = self.entries.get(name)
        if entry is not None:
            entry.failing = True
            entry.rule = Rule(rule.action, entry.rule.clear, entry.rule.takeover, rule.cause)
            return
        takeover = rule.takeover
        if takeover is Takeover.AUTO:
            delay = self.fail_act_delay_s()
            if delay > 0.1:
                if rule.action is not Action.WARN and self.delay_left_s == 0.0:
                    self.delay_left_s = delay
                takeover = Takeover.ALWAYS
            else:
                takeover = Takeover.MODE_SWITCH_ONLY
        self.entries[name] = _Entry(rule, takeover)
        if rule.action >= Action.HOLD:
            self.user_takeover = False

    def _select(
        self, armed: bool, intended_mode: str, mode_requested: bool, mode_can_run: Callable[[str], bool]
    ) -> Selection:
        """getSelectedAction."""
        if self.selected is Action.TERMINATE:
            return Selection(Action.TERMINATE)
        if not armed:
            return Selection()
        action, cause, takeover = Action.NONE, "", Takeover.ALWAYS
        for entry in self.entries.values():
            if entry.rule.action is Action.NONE:
                continue
            takeover = max(takeover, entry.takeover)
            if entry.rule.action > action:
                action, cause = entry.rule.action, entry.rule.cause
        delayed = Action.NONE
        if (
            self.delay_left_s > 0.0
            and not self.user_takeover
            and takeover <= Takeover.MODE_SWITCH_ONLY
            and action in DELAYABLE
        ):
            delayed, action, takeover = action, Action.HOLD, Takeover.MODE_SWITCH_ONLY
        want_takeover = mode_requested and self.selected > Action.WARN
        user_takeover = False
        if (
            action in TAKEOVER_ACTIONS
            and takeover <= Takeover.MODE_SWITCH_ONLY
            and (self.user_takeover or want_takeover)
        ):
            action, delayed, user_takeover = Action.WARN, Action.NONE, True
        action = _first_that_can_run(action, mode_can_run)
        returning = intended_mode in ("LAND", "RTL") and mode_can_run(intended_mode)
        if returning and Action.RTL in (action, delayed):
            action, delayed = Action.WARN, Action.NONE  # already landing or returning: no RTL on top
        return Selection(action, delayed, cause, user_takeover)


def _first_that_can_run(action: Action, mode_can_run: Callable[[str], bool]) -> Action:
    """getSelectedAction's switch: fall through to the next action whose mode can run (Terminate last)."""
    names = [a for a, _ in FALLBACK_CHAIN]
    if action not in names:
        return action
    for candidate, mode in FALLBACK_CHAIN[names.index(action) :]:
        if mode_can_run(mode):
            return candidate
    return Action.TERMINATE


def mode_from_action(action: Action, intended_mode: str) -> str:
    """FailsafeBase::modeFromAction: the navigation mode an action flies (the intended one otherwise)."""
    return {
        Action.FALLBACK_POSCTL: "POSCTL", Action.FALLBACK_ALTCTL: "ALTCTL", Action.FALLBACK_STAB: "STAB",
        Action.HOLD: "HOLD", Action.RTL: "RTL", Action.LAND: "LAND", Action.DESCEND: "DESCEND",
    }.get(action, intended_mode)  # fmt: skip
