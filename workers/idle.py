"""Availability policies: may ANGEL use this machine now? Pure functions of observations.

The thesis's ANGEL used only workstations "nobody else is using" and, when someone logged in,
"gracefully" left and restarted the net on the next machine. This module decides that, in the
shape HTCondor users know (START / SUSPEND / CONTINUE / PREEMPT), from one `Observation` at a
time. Nothing here reads a clock, a file or a process: the worker daemon builds the observation
(`workers.probes.read_observation`) and acts on the answer::

    state = PolicyState.initial()
    every few seconds:
        state = policy.decide(read_observation(trainer_pids, paused), state)
        RUN      -> let the Trainers run (resume them); start new work only if state.may_start
        SUSPEND  -> stop the Trainers computing now: the owner gets the CPU back at once
        RELEASE  -> checkpoint and hand the work back to the coordinator; start nothing

A `Predicate` is a condition on one observation that returns `Check(ok, reason)`. It is asked
in one of three phases, HTCondor's three questions:

* ``Phase.START``    -- may new work start here? (HTCondor START)
* ``Phase.KEEP``     -- may running work go on?   (the negation of HTCondor SUSPEND)
* ``Phase.CONTINUE`` -- may suspended work resume? (HTCondor CONTINUE)

Most predicates answer the same in every phase; `input_idle` and `load_below` take a separate
threshold per phase, which is how the `desktop` preset starts at a load below 0.3 but suspends
only above 0.5. A `Policy` is a condition (usually `all_of` several predicates) plus two
durations: `start_after`, how long START must hold without a break before new work may start,
and `suspend_grace`, how long work may stay suspended before it is released (HTCondor
MaxSuspendTime, then PREEMPT). The owner's manual pause (``angel worker pause``) is part of every
policy and releases at once, without suspending first.

Policies have a text form for the command line (`parse_policy`, syntax in `POLICY_SYNTAX`)
and every policy's `spec` parses back to an equal policy.
"""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum
from types import MappingProxyType
from typing import NamedTuple

__all__ = [
    "DEFAULT_START_AFTER",
    "DEFAULT_SUSPEND_GRACE",
    "POLICY_SYNTAX",
    "PRESETS",
    "Action",
    "AllOf",
    "Check",
    "InputIdle",
    "LoadBelow",
    "Observation",
    "Phase",
    "Policy",
    "PolicyState",
    "PolicySyntaxError",
    "Predicate",
    "Schedule",
    "Window",
    "all_of",
    "always",
    "input_idle",
    "load_below",
    "no_user",
    "not_paused",
    "parse_policy",
    "preset",
    "schedule",
]

DEFAULT_START_AFTER = 300.0
"""Seconds START must hold, unbroken, before new work starts (policies built without a preset)."""

DEFAULT_SUSPEND_GRACE = 600.0
"""Seconds work may stay suspended before it is released: HTCondor's MaxSuspendTime."""


# --------------------------------------------------------------------------------------------
# Observations and checks


@dataclass(frozen=True, slots=True)
class Observation:
    """What the worker saw at one moment. Unknown values are None, never guessed.

    `now` is POSIX seconds and is the only clock a policy reads; `local_time` is the machine's
    wall clock (naive, local zone) at the same moment, for schedules. `other_load` is the load
    average of processes other than ANGEL's own Trainers, per core. `paused` is the owner's
    ``angel worker pause``.
    """

    now: float
    local_time: datetime
    users_logged_in: int | None = None
    seconds_since_input: float | None = None
    other_load: float | None = None
    paused: bool = False


class Phase(StrEnum):
    """Which of HTCondor's three questions a predicate is asked."""

    START = "start"  # may new work start?
    KEEP = "keep"  # may running work go on? (failing it suspends)
    CONTINUE = "continue"  # may suspended work resume?


class Check(NamedTuple):
    """A predicate's answer: whether it holds, and why, in words for `angel status`."""

    ok: bool
    reason: str


# --------------------------------------------------------------------------------------------
# Small helpers


def _non_negative(what: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{what} must be a finite number >= 0, got {value!r}")
    return value


def _num(x: float) -> str:
    """Shortest text that parses back to exactly `x`: 15, 0.3, 12.5."""
    return str(int(x)) if x == int(x) and abs(x) < 1e15 else repr(x)


def _thresholds(start: float, keep: float, resume: float) -> str:
    if resume != start:
        return f"{_num(start)}/{_num(keep)}/{_num(resume)}"
    if keep != start:
        return f"{_num(start)}/{_num(keep)}"
    return _num(start)


def _dur(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f}".removesuffix(".0") + " min"
    return f"{seconds / 3600:.1f}".removesuffix(".0") + " h"


def _clock(minute: int) -> str:
    return f"{minute // 60:02d}:{minute % 60:02d}"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


# --------------------------------------------------------------------------------------------
# Predicates: one tiny ABC, a handful of implementations


class Predicate(ABC):
    """A condition on one `Observation`.

    Contract: `check` is pure and total -- the same answer for the same observation and phase,
    and no exception for any observation, including one where every field is unknown. A
    predicate that holds for START or CONTINUE also holds for KEEP (otherwise work would be
    suspended on the tick after it was allowed to run). `spec` is its text in `POLICY_SYNTAX`,
    and `parse_policy(spec)` gives back an equal predicate.
    """

    __slots__ = ()

    @abstractmethod
    def check(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        """Whether the condition holds for `obs`, asked as `phase`."""

    @property
    @abstractmethod
    def spec(self) -> str:
        """The predicate in `POLICY_SYNTAX`."""

    def __call__(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        return self.check(obs, phase)

    def __str__(self) -> str:
        return self.spec


@dataclass(frozen=True, slots=True)
class _Always(Predicate):
    def check(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        return Check(True, "always available")

    @property
    def spec(self) -> str:
        return "always"


@dataclass(frozen=True, slots=True)
class _NoUser(Predicate):
    def check(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        n = obs.users_logged_in
        if n is None:
            return Check(False, "logged-in users unknown: counted as in use")
        if n == 0:
            return Check(True, "nobody logged in")
        return Check(False, f"{_plural(n, 'user')} logged in")

    @property
    def spec(self) -> str:
        return "no-user"


@dataclass(frozen=True, slots=True)
class _NotPaused(Predicate):
    def check(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        if obs.paused:
            return Check(False, "paused by the owner (angel worker pause)")
        return Check(True, "not paused")

    @property
    def spec(self) -> str:
        return "not-paused"


always: Predicate = _Always()
"""Holds for every observation (a dedicated machine)."""

no_user: Predicate = _NoUser()
"""Holds when nobody is logged in (who / utmp count is 0). Unknown counts as in use."""

not_paused: Predicate = _NotPaused()
"""Holds unless the owner ran ``angel worker pause``. Every `Policy` applies it implicitly."""


@dataclass(frozen=True, slots=True)
class InputIdle(Predicate):
    """No keyboard or mouse input for a number of minutes, with one threshold per phase.

    When the idle time is unknown (no X11 / GNOME idle monitor / input device could be read)
    the input is counted as idle only if the observation says nobody is logged in at all
    (``users_logged_in == 0``): a headless box or one at its login screen. With anyone logged
    in, or the login count unknown too, it is counted as busy, so an unseen owner is never
    trampled; on such machines use `no_user` or `load_below` instead.
    """

    start: float  # minutes of idleness before new work may start
    keep: float  # minutes of idleness below which running work is suspended
    resume: float  # minutes of idleness before suspended work continues

    def __post_init__(self) -> None:
        for name in ("start", "keep", "resume"):
            object.__setattr__(self, name, _non_negative(f"idle {name}", getattr(self, name)))
        if self.keep > min(self.start, self.resume):
            raise ValueError(
                f"idle keep threshold ({_num(self.keep)} min) must not exceed the start "
                f"({_num(self.start)}) or continue ({_num(self.resume)}) threshold"
            )

    def minutes(self, phase: Phase) -> float:
        return {Phase.START: self.start, Phase.KEEP: self.keep, Phase.CONTINUE: self.resume}[phase]

    def check(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        need = self.minutes(phase) * 60.0
        idle = obs.seconds_since_input
        if idle is None or math.isnan(idle):
            if need <= 0.0:
                return Check(True, "input idle time unknown, none required")
            if obs.users_logged_in == 0:
                return Check(True, "input idle time unknown, nobody logged in: counted as idle")
            who = (
                "logged-in users unknown"
                if obs.users_logged_in is None
                else f"{_plural(obs.users_logged_in, 'user')} logged in"
            )
            return Check(False, f"input idle time unknown and {who}: counted as busy")
        idle = max(0.0, idle)
        if idle >= need:
            return Check(True, f"no input for {_dur(idle)} (>= {_dur(need)})")
        return Check(False, f"input {_dur(idle)} ago (< {_dur(need)} idle)")

    @property
    def spec(self) -> str:
        return "idle:" + _thresholds(self.start, self.keep, self.resume)


@dataclass(frozen=True, slots=True)
class LoadBelow(Predicate):
    """Load average from processes other than ANGEL's, per core, below a threshold per phase.

    Strictly below: ``load:0.5`` fails at exactly 0.5. Unknown load counts as busy.
    """

    start: float  # new work may start below this
    keep: float  # running work is suspended at or above this
    resume: float  # suspended work continues below this

    def __post_init__(self) -> None:
        for name in ("start", "keep", "resume"):
            value = _non_negative(f"load {name}", getattr(self, name))
            if value <= 0.0:
                raise ValueError(f"load {name} threshold must be above 0, got {_num(value)}")
            object.__setattr__(self, name, value)
        if self.keep < max(self.start, self.resume):
            raise ValueError(
                f"load keep threshold ({_num(self.keep)}) must not be below the start "
                f"({_num(self.start)}) or continue ({_num(self.resume)}) threshold"
            )

    def threshold(self, phase: Phase) -> float:
        return {Phase.START: self.start, Phase.KEEP: self.keep, Phase.CONTINUE: self.resume}[phase]

    def check(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        limit = self.threshold(phase)
        load = obs.other_load
        if load is None or math.isnan(load):
            return Check(False, "load from other processes unknown: counted as busy")
        if load < limit:
            return Check(True, f"other load {load:.2f} < {_num(limit)} per core")
        return Check(False, f"other load {load:.2f} >= {_num(limit)} per core")

    @property
    def spec(self) -> str:
        return "load:" + _thresholds(self.start, self.keep, self.resume)


_DAYS = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")  # datetime.weekday() order
_DAY = "|".join(_DAYS)
_DAYS_RE = re.compile(rf"^({_DAY})(?:-({_DAY}))?$")
_TIMES_RE = re.compile(r"^(\d{1,2}):(\d{2})-(\d{1,2}):(\d{2})$")
_DAY_MINUTES = 24 * 60


@dataclass(frozen=True, slots=True)
class Window:
    """Days of the week and a time of day: ``mon-fri 19:00-07:00``.

    A moment is inside when its day is one of the days *and* its time of day is inside the
    range, each judged on its own (as HTCondor's ClockDay / ClockMin expressions are). A range
    whose end comes before its start wraps midnight: ``mon-fri 19:00-07:00`` covers 00:00-07:00
    and 19:00-24:00 of each Monday to Friday, so Saturday 03:00 is *not* inside it -- add
    ``sat-sun`` for the weekend. Day ranges may wrap the week (``fri-mon``).
    """

    first_day: int = 0  # 0 = Monday, as datetime.weekday()
    last_day: int = 6
    start_minute: int = 0  # minute of the day the range starts, inclusive
    end_minute: int = _DAY_MINUTES  # minute it ends, exclusive; 1440 = midnight at the end

    def __post_init__(self) -> None:
        if not (0 <= self.first_day <= 6 and 0 <= self.last_day <= 6):
            raise ValueError(f"days must be 0 (mon) .. 6 (sun), got {self.first_day}-{self.last_day}")
        if not (0 <= self.start_minute < _DAY_MINUTES and 0 <= self.end_minute <= _DAY_MINUTES):
            raise ValueError(f"times must be 00:00 .. 24:00, got {self.start_minute}-{self.end_minute}")
        if self.start_minute == self.end_minute % _DAY_MINUTES and not self.full_day:
            raise ValueError("an empty time range: write 00:00-24:00, or leave the time out, for all day")

    @property
    def full_day(self) -> bool:
        return self.start_minute == 0 and self.end_minute == _DAY_MINUTES

    def contains(self, when: datetime) -> bool:
        day, minute = when.weekday(), when.hour * 60 + when.minute
        if self.first_day <= self.last_day:
            day_ok = self.first_day <= day <= self.last_day
        else:  # wraps the week: fri-mon
            day_ok = day >= self.first_day or day <= self.last_day
        if self.start_minute < self.end_minute:
            time_ok = self.start_minute <= minute < self.end_minute
        else:  # wraps midnight: 19:00-07:00
            time_ok = minute >= self.start_minute or minute < self.end_minute
        return day_ok and time_ok

    @property
    def spec(self) -> str:
        days = _DAYS[self.first_day]
        if self.last_day != self.first_day:
            days += "-" + _DAYS[self.last_day]
        times = f"{_clock(self.start_minute)}-{_clock(self.end_minute)}"
        if self.full_day:
            return days
        if (self.first_day, self.last_day) == (0, 6):
            return times
        return f"{days} {times}"

    @classmethod
    def parse(cls, text: str) -> Window:
        """``DAYS [HH:MM-HH:MM]`` or ``HH:MM-HH:MM``; raises `PolicySyntaxError`."""
        words = text.strip().lower().split()
        first, last, start, end = 0, 6, 0, _DAY_MINUTES
        if not words or len(words) > 2:
            raise PolicySyntaxError(text, text, "a schedule window is DAYS, DAYS HH:MM-HH:MM or HH:MM-HH:MM")
        if len(words) == 2 or _DAYS_RE.match(words[0]):
            days = _DAYS_RE.match(words[0])
            if days is None:
                raise PolicySyntaxError(text, text, f"{words[0]!r} is not a day or a day range like mon-fri")
            first = _DAYS.index(days.group(1))
            last = _DAYS.index(days.group(2)) if days.group(2) else first
            words = words[1:]
        if words:
            times = _TIMES_RE.match(words[0])
            if times is None:
                raise PolicySyntaxError(text, text, f"{words[0]!r} is not a time range like 19:00-07:00")
            h1, m1, h2, m2 = (int(g) for g in times.groups())
            if h1 > 23 or m1 > 59 or m2 > 59 or h2 > 24 or (h2 == 24 and m2 != 0):
                raise PolicySyntaxError(text, text, f"{words[0]!r} is not a time of day (00:00 .. 24:00)")
            start, end = h1 * 60 + m1, h2 * 60 + m2
        try:
            return cls(first, last, start, end)
        except ValueError as e:
            raise PolicySyntaxError(text, text, str(e)) from None


@dataclass(frozen=True, slots=True)
class Schedule(Predicate):
    """Inside one of the given windows of the local wall clock (the same in every phase)."""

    windows: tuple[Window, ...]

    def __post_init__(self) -> None:
        if not self.windows:
            raise ValueError("a schedule needs at least one window")

    def check(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        when = obs.local_time
        stamp = f"{_DAYS[when.weekday()].capitalize()} {when:%H:%M}"
        windows = ",".join(w.spec for w in self.windows)
        if any(w.contains(when) for w in self.windows):
            return Check(True, f"{stamp} is inside the schedule {windows}")
        return Check(False, f"{stamp} is outside the schedule {windows}")

    @property
    def spec(self) -> str:
        return "schedule:" + ",".join(w.spec for w in self.windows)


@dataclass(frozen=True, slots=True)
class AllOf(Predicate):
    """Every one of `predicates` holds. Build it with `all_of`, which also normalises."""

    predicates: tuple[Predicate, ...]

    def check(self, obs: Observation, phase: Phase = Phase.START) -> Check:
        checks = [p.check(obs, phase) for p in self.predicates]
        failed = [c.reason for c in checks if not c.ok]
        if failed:
            return Check(False, "; ".join(failed))
        return Check(True, "; ".join(c.reason for c in checks))

    @property
    def spec(self) -> str:
        return "+".join(p.spec for p in self.predicates)


def input_idle(minutes: float, *, keep: float | None = None, resume: float | None = None) -> InputIdle:
    """No keyboard/mouse input for `minutes` (START); `keep` and `resume` default to `minutes`.

    ``input_idle(15)`` starts after 15 idle minutes and suspends on any input; HTCondor's
    desktop numbers are ``input_idle(15, keep=1, resume=5)``. See `InputIdle` for unknowns.
    """
    return InputIdle(minutes, minutes if keep is None else keep, minutes if resume is None else resume)


def load_below(threshold: float, *, keep: float | None = None, resume: float | None = None) -> LoadBelow:
    """Other processes' load per core below `threshold` (START); `keep`/`resume` default to it."""
    return LoadBelow(
        threshold, threshold if keep is None else keep, threshold if resume is None else resume
    )


def schedule(windows: str | Iterable[Window]) -> Schedule:
    """Inside the given windows, e.g. ``schedule("mon-fri 19:00-07:00, sat-sun")``."""
    if isinstance(windows, str):
        parts = [w for w in windows.split(",") if w.strip()]
        if not parts:
            raise PolicySyntaxError(windows, windows, "a schedule needs at least one window")
        return Schedule(tuple(Window.parse(w) for w in parts))
    return Schedule(tuple(windows))


def all_of(*predicates: Predicate) -> Predicate:
    """All of `predicates` must hold: nested AllOfs flattened, duplicates and `always` dropped."""
    flat: list[Predicate] = []
    for p in predicates:
        for q in p.predicates if isinstance(p, AllOf) else (p,):
            if q != always and q not in flat:
                flat.append(q)
    if not flat:
        return always
    if len(flat) == 1:
        return flat[0]
    return AllOf(tuple(flat))


# --------------------------------------------------------------------------------------------
# The policy state machine


class Action(StrEnum):
    """What the worker does with the ANGEL work on this machine."""

    RUN = "run"  # let the Trainers run (resume them if they were suspended)
    SUSPEND = "suspend"  # stop the Trainers computing at once: the owner is back, maybe briefly
    RELEASE = "release"  # checkpoint, hand the work back for another machine, start nothing


@dataclass(frozen=True, slots=True)
class PolicyState:
    """The machine's availability after one decision; feed it to the next `Policy.decide`.

    `since` is when the current `action` began (for SUSPEND: when the suspension began, from
    which `suspend_grace` counts); `available_since` is when START last began to hold without
    a break (from which `start_after` counts), None while it does not hold. Both are None
    before the first decision.
    """

    action: Action
    may_start: bool
    reason: str
    since: float | None = None
    available_since: float | None = None

    def __post_init__(self) -> None:
        if self.may_start and self.action is not Action.RUN:
            raise ValueError(f"may_start with action {self.action.value}: new work starts only on RUN")

    @classmethod
    def initial(cls, now: float | None = None) -> PolicyState:
        """Before any observation: nothing of ours runs here, nothing may start."""
        return cls(Action.RELEASE, False, "no observation yet", since=now)


@dataclass(frozen=True, slots=True)
class Policy:
    """`condition` plus HTCondor's timings; `decide` is the whole state machine.

    * RELEASE -> RUN when START has held without a break for `start_after` seconds (and KEEP
      holds): new work may start (``may_start``).
    * RUN -> SUSPEND the moment KEEP fails (the owner is back); with `suspend_grace` 0 straight
      to RELEASE instead. ``may_start`` on RUN needs START to have held for `start_after`.
    * SUSPEND -> RUN when CONTINUE (and KEEP) holds again; SUSPEND -> RELEASE at the first
      decision at least `suspend_grace` seconds after the suspension began.
    * Any state -> RELEASE at once while the owner's pause is on; after it, START must hold
      for `start_after` again.
    """

    condition: Predicate = always
    start_after: float = DEFAULT_START_AFTER
    suspend_grace: float = DEFAULT_SUSPEND_GRACE

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_after", _non_negative("start-after", self.start_after))
        object.__setattr__(self, "suspend_grace", _non_negative("grace", self.suspend_grace))

    @property
    def spec(self) -> str:
        """The policy in `POLICY_SYNTAX`, timings included; `parse_policy` gives it back."""
        return f"{self.condition.spec},start-after:{_num(self.start_after)},grace:{_num(self.suspend_grace)}"

    def __str__(self) -> str:
        return self.spec

    def initial(self, now: float | None = None) -> PolicyState:
        """The state to feed the first `decide`: RELEASE, nothing may start (`PolicyState.initial`)."""
        return PolicyState.initial(now)

    def decide(self, obs: Observation, previous: PolicyState | None = None) -> PolicyState:
        """The next state from one observation and the state before it (pure)."""
        prev = PolicyState.initial() if previous is None else previous
        now = obs.now
        if obs.paused:
            return _state(prev, now, Action.RELEASE, False, f"released: {not_paused.check(obs).reason}", None)

        start = self.condition.check(obs, Phase.START)
        keep = self.condition.check(obs, Phase.KEEP)
        if not start.ok:
            available_since = None
        elif prev.available_since is None or prev.available_since > now:  # > now: clock went back
            available_since = now
        else:
            available_since = prev.available_since
        available_for = 0.0 if available_since is None else now - available_since
        warm = start.ok and keep.ok and available_for >= self.start_after

        if prev.action is Action.RUN:
            if not keep.ok:
                if self.suspend_grace <= 0.0:
                    return _state(prev, now, Action.RELEASE, False, f"released (no grace): {keep.reason}", available_since)
                reason = f"suspended: {keep.reason}; released in {_dur(self.suspend_grace)} unless it clears"
                return _state(prev, now, Action.SUSPEND, False, reason, available_since)
            return _state(prev, now, Action.RUN, warm, self._running(start, keep, available_for), available_since)

        if prev.action is Action.SUSPEND:
            began = prev.since if prev.since is not None and prev.since <= now else now
            suspended_for = now - began
            resume = self.condition.check(obs, Phase.CONTINUE)
            if resume.ok and keep.ok:
                reason = f"continued after {_dur(suspended_for)} suspended: {resume.reason}"
                if not warm:
                    reason += f"; {self._not_starting(start, keep, available_for)}"
                return _state(prev, now, Action.RUN, warm, reason, available_since)
            why = resume.reason if not resume.ok else keep.reason
            grace = _dur(self.suspend_grace)
            if suspended_for >= self.suspend_grace:
                reason = f"released after {_dur(suspended_for)} suspended (grace {grace}): {why}"
                return _state(prev, now, Action.RELEASE, False, reason, available_since)
            reason = f"suspended {_dur(suspended_for)} of {grace}: {why}"
            return PolicyState(Action.SUSPEND, False, reason, began, available_since)

        # RELEASE: wait for START to hold long enough
        if warm:
            return _state(prev, now, Action.RUN, True, f"available: {start.reason}", available_since)
        return _state(prev, now, Action.RELEASE, False, self._not_starting(start, keep, available_for), available_since)

    def _running(self, start: Check, keep: Check, available_for: float) -> str:
        if start.ok and available_for >= self.start_after:
            return f"running, new work may start: {start.reason}"
        return f"running ({keep.reason}); {self._not_starting(start, keep, available_for)}"

    def _not_starting(self, start: Check, keep: Check, available_for: float) -> str:
        if not start.ok:
            return f"not starting new work: {start.reason}"
        if not keep.ok:
            return f"not starting new work: {keep.reason}"
        return (
            f"waiting: available for {_dur(available_for)} of {_dur(self.start_after)} "
            f"before new work starts ({start.reason})"
        )


def _state(
    prev: PolicyState,
    now: float,
    action: Action,
    may_start: bool,
    reason: str,
    available_since: float | None,
) -> PolicyState:
    since = prev.since if action is prev.action and prev.since is not None and prev.since <= now else now
    return PolicyState(action, may_start, reason, since, available_since)


# --------------------------------------------------------------------------------------------
# Presets and the text form


PRESETS: Mapping[str, Policy] = MappingProxyType(
    {
        # A dedicated machine: run whenever the owner has not paused it.
        "always": Policy(always, start_after=0.0, suspend_grace=DEFAULT_SUSPEND_GRACE),
        # HTCondor's desktop example: START = KeyboardIdle > 15 min && NonCondorLoadAvg <= 0.3;
        # SUSPEND = KeyboardBusy (input in the last minute) || load >= 0.5;
        # CONTINUE = KeyboardIdle > 5 min && load <= 0.3; PREEMPT after MaxSuspendTime 10 min.
        "desktop": Policy(
            all_of(input_idle(15, keep=1, resume=5), load_below(0.3, keep=0.5)),
            start_after=0.0,  # 15 idle minutes are the hysteresis already
            suspend_grace=600.0,
        ),
        # The clock only: weeknights and whole weekends. Leaving the window is not a brief
        # absence that suspending could ride out, so release at once (grace 0).
        "nights-and-weekends": Policy(
            schedule("mon-fri 19:00-07:00,sat-sun"), start_after=0.0, suspend_grace=0.0
        ),
        # The thesis's rule: only machines nobody is logged in to; wait 5 minutes after a
        # logout in case they come straight back.
        "no-user": Policy(no_user, start_after=300.0, suspend_grace=600.0),
    }
)
"""The named policies; combine them with predicates and options in `parse_policy`."""


def preset(name: str) -> Policy:
    """The preset called `name`; raises `PolicySyntaxError` listing the names."""
    try:
        return PRESETS[name]
    except KeyError:
        raise PolicySyntaxError(name, name, f"no preset {name!r}; presets: {', '.join(PRESETS)}") from None


POLICY_SYNTAX = """\
availability policy syntax: TERM[,TERM...] (or +), every term must hold
  always | desktop | no-user | nights-and-weekends     presets (see PRESETS)
  idle:M[/K[/C]]      no keyboard/mouse input for M minutes before starting;
                      suspend below K, continue at C idle minutes (K, C default to M)
  load:X[/Y[/Z]]      load from other processes below X per core before starting;
                      suspend at Y, continue below Z (Y, Z default to X)
  schedule:W[,W...]   only inside these windows of the local clock, W = DAYS [HH:MM-HH:MM]
                      or HH:MM-HH:MM; DAYS = mon | mon-fri (mon tue wed thu fri sat sun)
  no-user             nobody logged in
  start-after:S       START must hold S seconds unbroken before new work starts (300)
  grace:S             suspended work is released after S seconds (600); S may end in s, m, h
examples: desktop | idle:15,load:0.5,grace:600 | schedule:mon-fri 19:00-07:00,sat-sun
          desktop+nights-and-weekends,start-after:120"""


class PolicySyntaxError(ValueError):
    """Policy text that does not parse; the message ends with `POLICY_SYNTAX`.

    `text` is the whole policy text, `term` the piece that failed, `problem` what is wrong.
    """

    def __init__(self, text: str, term: str, problem: str) -> None:
        self.text = text
        self.term = term
        self.problem = problem
        where = f" in {term!r}" if term and term != text else ""
        super().__init__(f"bad availability policy {text!r}{where}: {problem}\n{POLICY_SYNTAX}")


_SEPARATORS = re.compile(r"[,+]")
_WINDOW_START = re.compile(rf"^(?:\d|(?:{_DAY})\b)")
_SCHEDULE_TERM = re.compile(r"^schedule\s*:")
_DURATION = re.compile(r"^(.+?)\s*(s|m|min|h)?$")
_UNIT = {None: 1.0, "s": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0}
_TAKES_VALUE = ("idle", "load", "schedule", "grace", "start-after")


def parse_policy(text: str) -> Policy:
    """A `Policy` from its text (see `POLICY_SYNTAX`), for ``angel worker --policy``.

    Terms are combined with `all_of`. start-after and grace are the option if given, else the
    longest among the presets named, else `DEFAULT_START_AFTER` / `DEFAULT_SUSPEND_GRACE`.
    Raises `PolicySyntaxError` (a ValueError) naming the bad term, followed by the syntax.
    """
    if not text.strip():
        raise PolicySyntaxError(text, "", "empty policy")
    terms: list[str] = []
    for piece in (p.strip().lower() for p in _SEPARATORS.split(text)):
        if not piece:
            raise PolicySyntaxError(text, "", "an empty term (two separators in a row, or one at an end)")
        if terms and _SCHEDULE_TERM.match(terms[-1]) and _WINDOW_START.match(piece):
            terms[-1] += "," + piece  # the next window of the same schedule
        else:
            terms.append(piece)

    presets: list[Policy] = []
    predicates: list[Predicate] = []
    options: dict[str, float] = {}
    for term in terms:
        name, colon, arg = (s.strip() for s in term.partition(":"))
        if not colon:
            if name in PRESETS:
                presets.append(PRESETS[name])
                predicates.append(PRESETS[name].condition)  # in the order written
            elif name == "not-paused":
                predicates.append(not_paused)
            elif name in _TAKES_VALUE:
                raise PolicySyntaxError(text, term, f"{name} needs a value, e.g. {_example(name)}")
            elif _WINDOW_START.match(name):
                raise PolicySyntaxError(text, term, f"a schedule window goes after schedule:, e.g. schedule:{name}")
            else:
                raise PolicySyntaxError(text, term, f"unknown term {name!r}")
        elif name in ("idle", "load"):
            values = _numbers(text, term, arg)
            try:
                make = input_idle if name == "idle" else load_below
                predicates.append(make(values[0], keep=values[1], resume=values[2]))
            except ValueError as e:
                raise PolicySyntaxError(text, term, str(e)) from None
        elif name == "schedule":
            try:
                predicates.append(schedule(arg))
            except PolicySyntaxError as e:
                raise PolicySyntaxError(text, term, e.problem) from None
        elif name in ("grace", "start-after"):
            if name in options:
                raise PolicySyntaxError(text, term, f"{name} given twice")
            options[name] = _seconds(text, term, arg)
        elif name in PRESETS or name == "not-paused":
            raise PolicySyntaxError(text, term, f"{name} takes no value")
        else:
            raise PolicySyntaxError(text, term, f"unknown term {name!r}")

    return Policy(
        all_of(*predicates),
        start_after=options.get(
            "start-after", max((p.start_after for p in presets), default=DEFAULT_START_AFTER)
        ),
        suspend_grace=options.get(
            "grace", max((p.suspend_grace for p in presets), default=DEFAULT_SUSPEND_GRACE)
        ),
    )


def _numbers(text: str, term: str, arg: str) -> tuple[float, float | None, float | None]:
    parts = arg.split("/")
    if not 1 <= len(parts) <= 3:
        raise PolicySyntaxError(text, term, "at most three thresholds: start/keep/continue")
    values: list[float] = []
    for part in parts:
        try:
            value = float(part)
        except ValueError:
            raise PolicySyntaxError(text, term, f"{part.strip()!r} is not a number") from None
        if not math.isfinite(value) or value < 0:
            raise PolicySyntaxError(text, term, f"{part.strip()!r} must be a finite number >= 0")
        values.append(value)
    first = values[0]
    return first, values[1] if len(values) > 1 else None, values[2] if len(values) > 2 else None


def _seconds(text: str, term: str, arg: str) -> float:
    match = _DURATION.match(arg)
    try:
        value = float(match.group(1)) * _UNIT[match.group(2)] if match else math.nan
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise PolicySyntaxError(text, term, f"{arg!r} is not a duration >= 0 (seconds, or ending in s, m, h)")
    return value


def _example(name: str) -> str:
    return {
        "idle": "idle:15",
        "load": "load:0.5",
        "schedule": "schedule:mon-fri 19:00-07:00,sat-sun",
        "grace": "grace:600",
        "start-after": "start-after:300",
    }[name]
