"""Availability policies: predicates on fake observations, the state machine on a fake clock."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from datetime import datetime, timedelta

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from workers import idle
from workers.idle import (
    PRESETS,
    Action,
    AllOf,
    Check,
    InputIdle,
    LoadBelow,
    Observation,
    Phase,
    Policy,
    PolicyState,
    PolicySyntaxError,
    Schedule,
    Window,
    all_of,
    always,
    input_idle,
    load_below,
    no_user,
    not_paused,
    parse_policy,
    preset,
    schedule,
)

T0 = 1_700_000_000.0
MONDAY = datetime(2024, 1, 1)  # 2024-01-01 was a Monday
NOON = MONDAY.replace(hour=12)


def obs(
    now: float = T0,
    *,
    local: datetime = NOON,
    users: int | None = 0,
    idle_s: float | None = 3600.0,
    load: float | None = 0.0,
    paused: bool = False,
) -> Observation:
    return Observation(now, local, users, idle_s, load, paused)


def at(day: int, hh: int, mm: int = 0) -> datetime:
    """Local time on day `day` (0 = Monday) of the week of 2024-01-01."""
    return MONDAY + timedelta(days=day, hours=hh, minutes=mm)


# --------------------------------------------------------------------------------------------
# Simple predicates


def test_always_holds_for_anything() -> None:
    unknown = Observation(T0, NOON)
    for phase in Phase:
        assert always(unknown, phase) == Check(True, "always available")
    assert always.spec == "always"


def test_no_user() -> None:
    assert no_user(obs(users=0)).ok
    two = no_user(obs(users=2))
    assert not two.ok and "2 users" in two.reason
    assert not no_user(obs(users=1)).ok
    unknown = no_user(obs(users=None))
    assert not unknown.ok and "unknown" in unknown.reason


def test_not_paused() -> None:
    assert not_paused(obs()).ok
    paused = not_paused(obs(paused=True))
    assert not paused.ok and "angel worker pause" in paused.reason


def test_input_idle_threshold_is_inclusive() -> None:
    p = input_idle(15)
    assert p(obs(idle_s=900.0)).ok
    assert not p(obs(idle_s=899.9)).ok
    assert "input" in p(obs(idle_s=3.0)).reason
    assert not p(obs(idle_s=-5.0)).ok  # a clock skew reads as input just now


def test_input_idle_thresholds_per_phase() -> None:
    p = input_idle(15, keep=1, resume=5)  # HTCondor's StartIdleTime / KeyboardBusy / ContinueIdleTime
    four_min = obs(idle_s=240.0)
    assert not p(four_min, Phase.START).ok
    assert p(four_min, Phase.KEEP).ok
    assert not p(four_min, Phase.CONTINUE).ok
    assert p(obs(idle_s=300.0), Phase.CONTINUE).ok
    assert not p(obs(idle_s=59.0), Phase.KEEP).ok


def test_input_idle_unknown_counts_as_idle_only_when_nobody_is_logged_in() -> None:
    p = input_idle(15)
    nobody = p(obs(idle_s=None, users=0))
    assert nobody.ok and "nobody logged in" in nobody.reason
    someone = p(obs(idle_s=None, users=1))
    assert not someone.ok and "1 user logged in" in someone.reason
    nothing_known = p(obs(idle_s=None, users=None))
    assert not nothing_known.ok and "unknown" in nothing_known.reason
    assert input_idle(0)(obs(idle_s=None, users=None)).ok  # no idle time required at all


def test_input_idle_rejects_a_keep_threshold_stricter_than_start_or_continue() -> None:
    with pytest.raises(ValueError, match="keep"):
        input_idle(5, keep=10)
    with pytest.raises(ValueError):
        input_idle(-1)
    with pytest.raises(ValueError):
        input_idle(float("nan"))


def test_load_below_is_strict_and_unknown_is_busy() -> None:
    p = load_below(0.5)
    assert p(obs(load=0.49)).ok
    assert not p(obs(load=0.5)).ok
    unknown = p(obs(load=None))
    assert not unknown.ok and "unknown" in unknown.reason
    assert not p(obs(load=float("nan"))).ok


def test_load_below_thresholds_per_phase() -> None:
    p = load_below(0.3, keep=0.5)  # HTCondor's BackgroundLoad / HighLoad
    mid = obs(load=0.4)
    assert not p(mid, Phase.START).ok
    assert p(mid, Phase.KEEP).ok
    assert not p(mid, Phase.CONTINUE).ok
    assert not p(obs(load=0.5), Phase.KEEP).ok
    with pytest.raises(ValueError, match="keep"):
        load_below(0.5, keep=0.3)
    with pytest.raises(ValueError):
        load_below(0)


def test_all_of_needs_every_predicate_and_says_which_failed() -> None:
    p = all_of(input_idle(15), load_below(0.5))
    assert isinstance(p, AllOf)
    assert p(obs(idle_s=1000.0, load=0.1)).ok
    failed = p(obs(idle_s=1000.0, load=0.9))
    assert not failed.ok and "load" in failed.reason and "input" not in failed.reason
    both = p(obs(idle_s=10.0, load=0.9))
    assert "input" in both.reason and "load" in both.reason


def test_all_of_normalises() -> None:
    a, b = input_idle(15), load_below(0.5)
    assert all_of() == always
    assert all_of(a) == a
    assert all_of(always, a) == a
    assert all_of(a, all_of(b, a), always) == AllOf((a, b))


# --------------------------------------------------------------------------------------------
# Schedules


NIGHTS_AND_WEEKENDS = schedule("mon-fri 19:00-07:00, sat-sun")


@pytest.mark.parametrize(
    ("when", "inside"),
    [
        (at(0, 12), False),  # Monday noon
        (at(0, 18, 59), False),
        (at(0, 19), True),  # Monday evening
        (at(0, 23, 59), True),
        (at(1, 0), True),  # just after midnight into Tuesday
        (at(1, 6, 59), True),
        (at(1, 7), False),  # the end is exclusive
        (at(4, 23, 59), True),  # Friday night
        (at(5, 0), True),  # Saturday: the weekend window takes over at midnight
        (at(5, 3), True),
        (at(6, 12), True),  # Sunday
        (at(6, 23, 59), True),
        (at(7, 0), True),  # Monday 00:00 after the weekend: Monday's small hours
        (at(7, 6, 59), True),
        (at(7, 7), False),
    ],
)
def test_schedule_across_midnight_and_weekends(when: datetime, inside: bool) -> None:
    assert NIGHTS_AND_WEEKENDS(obs(local=when)).ok is inside


def test_nights_and_weekends_leave_out_exactly_weekday_working_hours() -> None:
    outside = [
        minute
        for minute in range(7 * 24 * 60)
        if not NIGHTS_AND_WEEKENDS(obs(local=MONDAY + timedelta(minutes=minute))).ok
    ]
    expected = [d * 1440 + m for d in range(5) for m in range(7 * 60, 19 * 60)]
    assert outside == expected  # Mon-Fri 07:00-19:00, nothing else: no gap at any midnight


def test_window_days_are_judged_on_their_own() -> None:
    friday_late = schedule("fri 22:00-02:00")
    assert friday_late(obs(local=at(4, 23))).ok
    assert friday_late(obs(local=at(4, 1))).ok  # Friday's own small hours
    assert not friday_late(obs(local=at(5, 1))).ok  # not Saturday's: add "sat 00:00-02:00"


def test_window_syntax() -> None:
    assert Window.parse("mon-fri 19:00-07:00") == Window(0, 4, 19 * 60, 7 * 60)
    assert Window.parse("sat-sun") == Window(5, 6)
    assert Window.parse("22:00-24:00") == Window(0, 6, 22 * 60, 1440)
    assert Window.parse("SUN") == Window(6, 6)
    weekend_wrap = schedule("fri-mon")
    assert [weekend_wrap(obs(local=at(d, 12))).ok for d in range(7)] == [
        True, False, False, False, True, True, True,
    ]  # fmt: skip
    assert schedule("00:00-24:00")(obs(local=at(2, 3))).ok
    assert schedule("22:00-00:00")(obs(local=at(2, 23))).ok
    assert not schedule("22:00-00:00")(obs(local=at(2, 0, 30))).ok


@pytest.mark.parametrize(
    "bad",
    ["", "funday", "mon-fri 25:00-07:00", "mon 07:00-07:00", "07:00", "mon-fri 19:00-07:00 extra",
     "mon-xyz", "19:60-20:00", "24:30-01:00"],
)  # fmt: skip
def test_schedule_errors(bad: str) -> None:
    with pytest.raises(PolicySyntaxError):
        schedule(bad)


def test_schedule_reason_names_the_moment() -> None:
    reason = NIGHTS_AND_WEEKENDS(obs(local=at(1, 10, 5))).reason
    assert "Tue 10:05" in reason and "outside" in reason


# --------------------------------------------------------------------------------------------
# The state machine on a fake clock


@dataclass
class Desk:
    """A fake machine under a policy: a clock, the owner's last input, the others' load."""

    policy: Policy
    now: float = T0
    local0: datetime = NOON
    last_input: float | None = T0 - 3600.0
    users: int | None = 1
    load: float | None = 0.0
    paused: bool = False
    state: PolicyState = field(default_factory=PolicyState.initial)

    def wait(self, seconds: float) -> PolicyState:
        self.now += seconds
        return self.tick()

    def touch(self) -> PolicyState:
        """The owner types something now."""
        self.last_input = self.now
        return self.tick()

    def tick(self) -> PolicyState:
        idle_s = None if self.last_input is None else self.now - self.last_input
        local = self.local0 + timedelta(seconds=self.now - T0)
        o = Observation(self.now, local, self.users, idle_s, self.load, self.paused)
        self.state = self.policy.decide(o, self.state)
        return self.state


def test_initial_state_runs_nothing() -> None:
    s = PolicyState.initial()
    assert (s.action, s.may_start) == (Action.RELEASE, False)
    assert PRESETS["desktop"].initial(T0) == PolicyState.initial(T0)
    with pytest.raises(ValueError, match="may_start"):
        PolicyState(Action.SUSPEND, True, "no")


def test_may_start_only_after_start_after_of_unbroken_availability() -> None:
    desk = Desk(parse_policy("idle:10,start-after:300,grace:600"), last_input=T0)
    assert desk.tick().action is Action.RELEASE  # owner just left
    s = desk.wait(599)
    assert (s.action, s.may_start) == (Action.RELEASE, False)
    s = desk.wait(1)  # 10 idle minutes: START holds from now
    assert (s.action, s.may_start, s.available_since) == (Action.RELEASE, False, T0 + 600)
    assert "waiting" in s.reason
    assert desk.wait(299).may_start is False
    s = desk.wait(1)
    assert (s.action, s.may_start) == (Action.RUN, True)
    assert s.since == T0 + 900


def test_a_break_in_availability_restarts_the_start_after_count() -> None:
    desk = Desk(parse_policy("load:0.5,start-after:300"))
    desk.tick()
    desk.wait(200)
    desk.load = 0.9  # someone's compile
    assert desk.wait(10).available_since is None
    desk.load = 0.1
    assert desk.wait(10).available_since == desk.now
    assert desk.wait(299).may_start is False
    assert desk.wait(1).may_start is True


def test_owner_returns_suspend_at_once_then_continue_within_grace() -> None:
    desk = Desk(PRESETS["desktop"])  # idle:15/1/5 + load:0.3/0.5, grace 600
    assert desk.tick().action is Action.RUN
    desk.wait(120)
    s = desk.touch()
    assert (s.action, s.may_start, s.since) == (Action.SUSPEND, False, desk.now)
    t_arrive = desk.now
    desk.wait(30)
    s = desk.touch()  # still typing
    assert s.action is Action.SUSPEND and s.since == t_arrive
    s = desk.wait(299)  # the owner leaves; CONTINUE needs 5 idle minutes
    assert s.action is Action.SUSPEND
    s = desk.wait(1)
    assert s.action is Action.RUN and "continued" in s.reason
    assert s.may_start is False  # START needs 15 idle minutes
    assert desk.wait(599).may_start is False
    assert desk.wait(1).may_start is True


def test_owner_stays_release_after_exactly_the_grace() -> None:
    desk = Desk(PRESETS["desktop"])
    desk.tick()
    desk.wait(60)
    s = desk.touch()
    assert s.action is Action.SUSPEND
    t_arrive = desk.now
    while desk.now < t_arrive + 570:
        desk.wait(30)
        assert desk.touch().action is Action.SUSPEND
    assert desk.now == t_arrive + 570
    assert desk.wait(29.9).action is Action.SUSPEND
    s = desk.wait(0.1)
    assert desk.now - t_arrive == pytest.approx(600)
    assert (s.action, s.may_start) == (Action.RELEASE, False)
    assert "grace" in s.reason
    # released work stays released even if the owner now leaves for a moment
    assert desk.wait(400).action is Action.RELEASE


def test_release_counts_from_the_suspension_not_the_last_input() -> None:
    desk = Desk(parse_policy("idle:15,start-after:0,grace:600"))
    desk.tick()
    desk.touch()
    s = desk.wait(600)  # idle:15 cannot continue within a 10-minute grace
    assert s.action is Action.RELEASE


def test_load_between_thresholds_keeps_running_but_takes_no_new_work() -> None:
    desk = Desk(PRESETS["desktop"])
    assert desk.tick().may_start is True
    desk.load = 0.4
    s = desk.wait(10)
    assert (s.action, s.may_start) == (Action.RUN, False)
    desk.load = 0.6
    assert desk.wait(10).action is Action.SUSPEND
    desk.load = 0.2
    s = desk.wait(10)
    assert (s.action, s.may_start) == (Action.RUN, True)  # no input for an hour, load low


def test_pause_releases_at_once_and_resume_needs_start_after_again() -> None:
    desk = Desk(parse_policy("no-user"), users=0)  # start-after 300
    desk.tick()
    assert desk.wait(300).action is Action.RUN
    desk.paused = True
    s = desk.wait(5)
    assert (s.action, s.may_start, s.available_since) == (Action.RELEASE, False, None)
    assert "paused" in s.reason
    assert desk.wait(3600).action is Action.RELEASE
    desk.paused = False
    s = desk.wait(5)
    assert (s.action, s.may_start) == (Action.RELEASE, False)
    assert desk.wait(299).action is Action.RELEASE
    assert desk.wait(1).action is Action.RUN


def test_pause_releases_suspended_work_without_waiting_for_the_grace() -> None:
    desk = Desk(PRESETS["desktop"])
    desk.tick()
    assert desk.touch().action is Action.SUSPEND
    desk.paused = True
    assert desk.wait(1).action is Action.RELEASE


def test_no_grace_releases_straight_from_run() -> None:
    desk = Desk(parse_policy("desktop,grace:0"))
    desk.tick()
    s = desk.touch()
    assert (s.action, s.may_start) == (Action.RELEASE, False)


def test_no_user_login_suspends_and_logout_within_grace_continues() -> None:
    desk = Desk(PRESETS["no-user"], users=0)
    desk.tick()
    assert desk.wait(300).may_start is True
    desk.users = 1
    assert desk.wait(5).action is Action.SUSPEND
    desk.users = 0
    s = desk.wait(120)
    assert (s.action, s.may_start) == (Action.RUN, False)  # continues; new work after 5 minutes
    assert desk.wait(300).may_start is True


def test_nights_and_weekends_over_a_weekend() -> None:
    desk = Desk(PRESETS["nights-and-weekends"], local0=at(4, 18, 50), users=1, last_input=None, load=None)
    assert desk.tick().action is Action.RELEASE  # Friday 18:50
    assert desk.wait(600).may_start is True  # 19:00
    for _ in range(int((at(7, 7) - at(4, 19)).total_seconds() // 600) - 1):
        s = desk.wait(600)
        assert (s.action, s.may_start) == (Action.RUN, True), desk.state.reason
    assert desk.local0 + timedelta(seconds=desk.now - T0) == at(7, 6, 50)
    s = desk.wait(600)  # Monday 07:00: straight to RELEASE, grace 0
    assert (s.action, s.may_start) == (Action.RELEASE, False)


def test_clock_going_back_neither_crashes_nor_starts_early() -> None:
    desk = Desk(parse_policy("load:0.5,start-after:300"))
    desk.tick()
    desk.wait(200)
    s = desk.wait(-1000)
    assert s.action is Action.RELEASE and s.available_since == desk.now
    assert desk.wait(299).may_start is False
    assert desk.wait(1).may_start is True


def test_reasons_are_readable() -> None:
    desk = Desk(PRESETS["desktop"])
    s = desk.tick()
    assert s.reason.startswith("available") and "no input for" in s.reason
    s = desk.touch()
    assert s.reason.startswith("suspended") and "10 min" in s.reason


# --------------------------------------------------------------------------------------------
# Text form


def test_presets() -> None:
    d = PRESETS["desktop"]
    assert d.condition == AllOf((InputIdle(15, 1, 5), LoadBelow(0.3, 0.5, 0.3)))
    assert (d.start_after, d.suspend_grace) == (0, 600)
    assert PRESETS["no-user"] == Policy(no_user, start_after=300, suspend_grace=600)
    assert PRESETS["always"].condition == always
    nw = PRESETS["nights-and-weekends"]
    assert nw.condition == Schedule((Window(0, 4, 1140, 420), Window(5, 6)))
    assert nw.suspend_grace == 0
    for name, policy in PRESETS.items():
        assert parse_policy(name) == policy == preset(name)
    with pytest.raises(PolicySyntaxError, match="presets"):
        preset("laptop")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("idle:15", Policy(InputIdle(15, 15, 15), 300, 600)),
        ("idle:15,load:0.5", Policy(AllOf((InputIdle(15, 15, 15), LoadBelow(0.5, 0.5, 0.5))))),
        ("load:0.3/0.5", Policy(LoadBelow(0.3, 0.5, 0.3))),
        ("idle:15/1/5+load:0.3/0.5,start-after:0", Policy(PRESETS["desktop"].condition, 0, 600)),
        (" Desktop , GRACE:300 ", Policy(PRESETS["desktop"].condition, 0, 300)),
        ("grace:10m,start-after:1h", Policy(always, 3600, 600)),
        ("schedule:mon-fri 19:00-07:00,sat-sun", Policy(PRESETS["nights-and-weekends"].condition)),
        ("schedule: mon-fri 19:00-07:00, sat-sun, grace:60", Policy(PRESETS["nights-and-weekends"].condition, 300, 60)),
        ("schedule:mon-fri 19:00-07:00+sat-sun+no-user", Policy(all_of(NIGHTS_AND_WEEKENDS, no_user))),
        (
            "desktop+nights-and-weekends",  # the longer start-after and grace of the two presets
            Policy(all_of(PRESETS["desktop"].condition, NIGHTS_AND_WEEKENDS), 0, 600),
        ),
        ("no-user+always", Policy(no_user, 300, 600)),
        ("not-paused", Policy(not_paused)),
    ],
)
def test_parse_policy(text: str, expected: Policy) -> None:
    assert parse_policy(text) == expected


@pytest.mark.parametrize(
    "text",
    ["desktop", "always", "no-user", "nights-and-weekends", "idle:15,load:0.5", "idle:0.25/0.1",
     "load:0.3/0.5/0.2,grace:0", "schedule:fri 22:00-24:00,sat 00:00-02:00,start-after:60",
     "desktop+schedule:mon-fri 19:00-07:00,sat-sun,grace:300", "schedule:22:00-06:00+idle:30"],
)  # fmt: skip
def test_spec_round_trips(text: str) -> None:
    policy = parse_policy(text)
    assert parse_policy(policy.spec) == policy
    assert parse_policy(policy.spec).spec == policy.spec == str(policy)


@pytest.mark.parametrize(
    ("text", "term"),
    [
        ("", ""),
        ("   ", ""),
        ("bogus", "bogus"),
        ("idle", "idle"),
        ("idle:", "idle:"),
        ("idle:abc", "idle:abc"),
        ("idle:-1", "idle:-1"),
        ("idle:inf", "idle:inf"),
        ("idle:5/10", "idle:5/10"),  # keep stricter than start
        ("idle:1/1/1/1", "idle:1/1/1/1"),
        ("load:0", "load:0"),
        ("load:nan", "load:nan"),
        ("desktop,,grace:5", ""),
        ("desktop,", ""),
        ("desktop:3", "desktop:3"),
        ("grace:600,grace:300", "grace:300"),
        ("grace:ten", "grace:ten"),
        ("grace:-5", "grace:-5"),
        ("schedule:", "schedule:"),
        ("schedule:funday", "schedule:funday"),
        ("schedule:mon-fri 25:00-07:00", "schedule:mon-fri 25:00-07:00"),
        ("desktop,sat-sun", "sat-sun"),
    ],
)
def test_parse_policy_errors_show_the_syntax(text: str, term: str) -> None:
    with pytest.raises(PolicySyntaxError) as info:
        parse_policy(text)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.text == text and err.term == term and err.problem
    message = str(err)
    assert "idle:M" in message and "schedule:" in message and "desktop" in message
    assert repr(text) in message


# --------------------------------------------------------------------------------------------
# Properties


minutes = st.floats(0, 60, allow_nan=False, allow_subnormal=False)
loads = st.floats(0.01, 2.0, allow_nan=False, allow_subnormal=False)
days = st.integers(0, 6)
clock_minutes = st.integers(0, 1439)


@st.composite
def windows(draw: st.DrawFn) -> Window:
    start = draw(clock_minutes)
    end = draw(st.integers(0, 1440).filter(lambda e: e % 1440 != start))
    if draw(st.booleans()):
        start, end = 0, 1440
    return Window(draw(days), draw(days), start, end)


@st.composite
def idle_predicates(draw: st.DrawFn) -> InputIdle:
    keep = draw(minutes)
    return InputIdle(keep + draw(minutes), keep, keep + draw(minutes))


@st.composite
def load_predicates(draw: st.DrawFn) -> LoadBelow:
    keep = draw(loads)
    return LoadBelow(draw(st.floats(0.01, keep)), keep, draw(st.floats(0.01, keep)))


predicates = st.one_of(
    st.just(always),
    st.just(no_user),
    st.just(not_paused),
    idle_predicates(),
    load_predicates(),
    st.lists(windows(), min_size=1, max_size=3).map(lambda ws: Schedule(tuple(ws))),
)
durations = st.sampled_from([0.0, 60.0, 300.0, 600.0]) | st.floats(0, 2000, allow_nan=False, allow_subnormal=False)
policies = st.one_of(
    st.sampled_from(list(PRESETS.values())),
    st.builds(
        lambda ps, start_after, grace: Policy(all_of(*ps), start_after, grace),
        st.lists(predicates, max_size=4),
        durations,
        durations,
    ),
)


@given(policies)
def test_every_policy_round_trips_through_its_spec(policy: Policy) -> None:
    assert parse_policy(policy.spec) == policy


SAME = "same"
Step = tuple[float, str, object, object, bool]  # dt, keyboard, users (or SAME), load (or SAME), pause toggle
steps = st.lists(
    st.tuples(
        st.sampled_from([0.0, 1.0, 5.0, 30.0, 60.0, 120.0, 300.0])
        | st.floats(0, 700, allow_nan=False, allow_subnormal=False),  # seconds since the last tick
        st.sampled_from(["idle"] * 10 + ["touch", "touch", "unknown"]),  # the owner's keyboard
        st.sampled_from([SAME] * 6 + [None, 0, 1, 2]),  # users logged in
        st.sampled_from([SAME] * 4 + [None]) | st.floats(0, 1.5, allow_nan=False, allow_subnormal=False),
        st.sampled_from([False] * 14 + [True]),  # toggle the owner's pause
    ),
    min_size=1,
    max_size=80,
)


def _timeline(policy: Policy, start: datetime, raw: list[Step]) -> tuple[list[Observation], list[PolicyState]]:
    """Feed `policy` a sticky timeline: values change only now and then, as on a real desk."""
    now, observations, states = T0, [], []
    state = PolicyState.initial()
    idle_s: float | None = 3600.0
    users: int | None = 0
    load: float | None = 0.0
    paused = False
    for dt, keyboard, new_users, new_load, toggle in raw:
        now += dt
        if keyboard == "touch":
            idle_s = 0.0
        elif keyboard == "unknown":
            idle_s = None
        else:
            idle_s = (idle_s or 0.0) + dt
        if new_users != SAME:
            assert new_users is None or isinstance(new_users, int)
            users = new_users
        if new_load != SAME:
            assert new_load is None or isinstance(new_load, float)
            load = new_load
        paused = paused != toggle
        o = Observation(now, start + timedelta(seconds=now - T0), users, idle_s, load, paused)
        state = policy.decide(o, state)
        observations.append(o)
        states.append(state)
    return observations, states


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(policies, st.datetimes(datetime(2024, 1, 1), datetime(2024, 12, 31)), steps)
def test_state_machine_invariants(policy: Policy, start: datetime, raw: list[Step]) -> None:
    observations, states = _timeline(policy, start, raw)
    cond = policy.condition

    def holds(i: int, phase: Phase) -> bool:
        return cond.check(observations[i], phase).ok

    prev = PolicyState.initial()
    for i, (o, s) in enumerate(zip(observations, states)):
        event(f"{prev.action.value} -> {s.action.value}{' (may start)' if s.may_start else ''}")
        # new work starts only on RUN (also enforced by PolicyState itself)
        assert not (s.may_start and s.action is not Action.RUN)
        # the pause always wins, and never by way of a suspension
        if o.paused:
            assert s.action is Action.RELEASE
        # the owner is back while running: suspended at once (released at once only with no grace)
        if prev.action is Action.RUN and not o.paused and not holds(i, Phase.KEEP):
            assert s.action is (Action.RELEASE if policy.suspend_grace == 0 else Action.SUSPEND)
        # may_start: START (and no pause) held at every tick of the last start_after seconds
        if s.may_start:
            j = i  # the latest tick at least start_after before this one
            while o.now - observations[j].now < policy.start_after:
                j -= 1
                assert j >= 0, "may_start before START could have held for start_after"
            for m in range(j, i + 1):
                assert holds(m, Phase.START) and not observations[m].paused, (i, m)
        # RELEASE without a pause only after being unavailable for at least the grace
        if s.action is Action.RELEASE and prev.action is not Action.RELEASE and not o.paused:
            k = i - 1
            while k >= 0 and states[k].action is Action.SUSPEND:
                k -= 1
            began = k + 1  # the first tick of the unavailability (i itself with grace 0)
            assert o.now - observations[began].now >= policy.suspend_grace
            assert not holds(began, Phase.KEEP)
            for m in range(began + 1, i + 1):
                assert not (holds(m, Phase.CONTINUE) and holds(m, Phase.KEEP))
        prev = s


def test_module_exports_exist() -> None:
    for name in idle.__all__:
        assert hasattr(idle, name), name
    assert set(idle.__all__) >= {"Observation", "Policy", "PolicyState", "Action", "parse_policy", "PRESETS"}
    assert re.search(r"\bidle:M\b", idle.POLICY_SYNTAX)
