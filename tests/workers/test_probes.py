"""Probes: well-typed values or None on any machine, never an exception.

Fake tools are tiny shell scripts on a private PATH, so the real subprocess path is exercised;
fake utmp files, /proc trees and /dev/input directories live under tmp_path.
"""

from __future__ import annotations

import os
import stat
import struct
import subprocess
import time
from pathlib import Path

import pytest

from workers import probes
from workers.idle import PRESETS, Observation, PolicyState
from workers.probes import (
    input_devices_idle_seconds,
    mutter_idle_seconds,
    other_load,
    read_observation,
    seconds_since_input,
    users_logged_in,
    xprintidle_seconds,
)

UTMP = struct.Struct("=h2xi32s4s32s256shhi2i4i20s")
DEAD_PID = 2**31 - 1  # above any pid_max: no such process


def tool(bin_dir: Path, name: str, body: str) -> Path:
    bin_dir.mkdir(exist_ok=True)
    path = bin_dir / name
    path.write_text(f"#!/bin/sh\n{body}\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


def utmp_record(ut_type: int, pid: int, user: str, line: str = "pts/0") -> bytes:
    return UTMP.pack(ut_type, pid, line.encode(), b"ts/0", user.encode(), b"host", 0, 0, 0, 0, 0, 0, 0, 0, 0, b"")


# --------------------------------------------------------------------------------------------
# On this machine, as it is


def test_probes_on_this_machine_are_typed_or_none() -> None:
    users = users_logged_in()
    assert users is None or (isinstance(users, int) and users >= 0)
    idle_s = seconds_since_input(timeout=1.0)
    assert idle_s is None or (isinstance(idle_s, float) and idle_s >= 0)
    load = other_load()
    assert load is None or (isinstance(load, float) and load >= 0)
    mine = other_load([os.getpid()], window=0.05)
    assert mine is None or (isinstance(mine, float) and mine >= 0)


def test_read_observation_feeds_a_policy() -> None:
    before = time.time()
    o = read_observation([os.getpid(), DEAD_PID], paused=True, window=0.05)
    assert isinstance(o, Observation)
    assert before <= o.now <= time.time() and o.paused is True
    assert abs(o.local_time.timestamp() - o.now) < 5
    for policy in PRESETS.values():
        state = policy.decide(o, PolicyState.initial())
        assert state.action.value == "release"  # paused


def test_read_observation_positional_call_as_the_daemon_makes_it() -> None:
    o = read_observation([], False)
    assert o.paused is False and (o.other_load is None or o.other_load >= 0)


# --------------------------------------------------------------------------------------------
# Missing or broken tools


def test_without_any_tool_everything_is_unknown(tmp_path: Path) -> None:
    env = {
        "PATH": str(tmp_path / "empty"),
        "DISPLAY": ":0",
        "DBUS_SESSION_BUS_ADDRESS": f"unix:path={tmp_path}/no-bus",
    }
    assert xprintidle_seconds(env=env) is None
    assert mutter_idle_seconds(env=env) is None
    assert seconds_since_input(env=env, input_dir=tmp_path / "no-input") is None
    assert users_logged_in(utmp_paths=[tmp_path / "no-utmp"], env=env) is None


def test_subprocess_failures_never_escape(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bin_dir = tmp_path / "bin"
    for name in ("xprintidle", "gdbus", "dbus-send", "who"):
        tool(bin_dir, name, "echo 1000")

    def boom(*args: object, **kwargs: object) -> object:
        raise OSError("exec failed")

    monkeypatch.setattr(subprocess, "run", boom)
    env = {"PATH": str(bin_dir), "DISPLAY": ":0", "DBUS_SESSION_BUS_ADDRESS": "unix:path=/x"}
    assert xprintidle_seconds(env=env) is None
    assert mutter_idle_seconds(env=env) is None
    assert users_logged_in(utmp_paths=[], env=env) is None


def test_unexpected_errors_are_swallowed(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: object, **kwargs: object) -> object:
        raise RuntimeError("something nobody thought of")

    monkeypatch.setattr(probes, "_run", broken)
    monkeypatch.setattr(probes, "_cpu_ticks", broken)
    env = {"PATH": "/usr/bin:/bin", "DISPLAY": ":0", "DBUS_SESSION_BUS_ADDRESS": "unix:path=/x"}
    assert xprintidle_seconds(env=env) is None
    assert mutter_idle_seconds(env=env) is None
    assert users_logged_in(utmp_paths=[], env=env) is None
    assert other_load([os.getpid()], window=0.01) is None
    o = read_observation([os.getpid()], False, window=0.01, env=env)
    assert o.other_load is None


def test_load_average_unavailable(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_loadavg() -> tuple[float, float, float]:
        raise OSError("getloadavg unavailable")

    assert other_load(loadavg=no_loadavg) is None
    assert other_load(loadavg=lambda: (float("nan"), 0.0, 0.0)) is None
    assert other_load(loadavg=lambda: (1.0, 0.0, 0.0), cpu_count=lambda: None) == 1.0


def test_a_hanging_tool_times_out(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    tool(bin_dir, "gdbus", "exec sleep 30")
    tool(bin_dir, "dbus-send", "exec sleep 30")
    env = {"PATH": f"{bin_dir}:/usr/bin:/bin", "DBUS_SESSION_BUS_ADDRESS": "unix:path=/x"}
    t0 = time.monotonic()
    assert mutter_idle_seconds(env=env, timeout=0.2) is None
    assert time.monotonic() - t0 < 5


# --------------------------------------------------------------------------------------------
# Idle time sources, with fake tools


def test_xprintidle_on_x11(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    tool(bin_dir, "xprintidle", "echo 65000")
    x11 = {"PATH": str(bin_dir), "DISPLAY": ":0", "XDG_SESSION_TYPE": "x11"}
    assert xprintidle_seconds(env=x11) == 65.0
    assert seconds_since_input(env=x11, input_dir=tmp_path / "none") == 65.0
    # on Wayland xprintidle sees only XWayland clients: not asked
    assert xprintidle_seconds(env={**x11, "XDG_SESSION_TYPE": "wayland"}) is None
    assert xprintidle_seconds(env={**x11, "WAYLAND_DISPLAY": "wayland-0"}) is None
    assert xprintidle_seconds(env={"PATH": str(bin_dir)}) is None  # no display


def test_xprintidle_garbage_or_failure(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    tool(bin_dir, "xprintidle", "echo 'could not open display'")
    env = {"PATH": str(bin_dir), "DISPLAY": ":0"}
    assert xprintidle_seconds(env=env) is None
    tool(bin_dir, "xprintidle", "echo 5; exit 1")
    assert xprintidle_seconds(env=env) is None


def test_mutter_over_gdbus(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    tool(bin_dir, "gdbus", 'echo "(uint64 4200,)"')
    wayland = {"PATH": str(bin_dir), "XDG_SESSION_TYPE": "wayland", "DBUS_SESSION_BUS_ADDRESS": "unix:path=/x"}
    assert mutter_idle_seconds(env=wayland) == 4.2
    assert seconds_since_input(env=wayland, input_dir=tmp_path / "none") == 4.2


def test_mutter_falls_back_to_dbus_send(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    tool(bin_dir, "gdbus", "echo 'Error: GDBus.Error:org.freedesktop.DBus.Error.ServiceUnknown' >&2; exit 1")
    tool(bin_dir, "dbus-send", 'echo "method return time=1.0 sender=:1.2 -> destination=:1.9 serial=7"; echo "   uint64 7000"')
    env = {"PATH": str(bin_dir), "DBUS_SESSION_BUS_ADDRESS": "unix:path=/x"}
    assert mutter_idle_seconds(env=env) == 7.0


def test_mutter_needs_a_session_bus(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    tool(bin_dir, "gdbus", 'echo "(uint64 4200,)"')
    assert mutter_idle_seconds(env={"PATH": str(bin_dir)}) is None  # would try to autolaunch a bus
    runtime = tmp_path / "run"
    runtime.mkdir()
    assert mutter_idle_seconds(env={"PATH": str(bin_dir), "XDG_RUNTIME_DIR": str(runtime)}) is None
    # a real socket at $XDG_RUNTIME_DIR/bus counts as a session bus
    import socket

    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(runtime / "bus"))
        assert mutter_idle_seconds(env={"PATH": str(bin_dir), "XDG_RUNTIME_DIR": str(runtime)}) == 4.2


def test_input_device_times(tmp_path: Path) -> None:
    devices = tmp_path / "input"
    devices.mkdir()
    for name in ("event3", "mice", "js0", "by-id"):
        (devices / name).touch()
    assert input_devices_idle_seconds(input_dir=devices) is None  # nothing ever accessed since created
    created = (devices / "event3").stat().st_ctime
    later = created + 70.0  # accessed after its last inode change
    os.utime(devices / "event3", (later, created))
    os.utime(devices / "js0", (later + 20, created))  # a joystick: not a keyboard or mouse
    assert input_devices_idle_seconds(now=later + 30.0, input_dir=devices) == pytest.approx(30.0)
    assert input_devices_idle_seconds(now=later - 10.0, input_dir=devices) == 0.0  # never negative
    assert input_devices_idle_seconds(input_dir=tmp_path / "absent") is None


# --------------------------------------------------------------------------------------------
# Logged-in users


def test_utmp_counts_live_distinct_users(tmp_path: Path) -> None:
    me = os.getpid()
    data = b"".join(
        [
            utmp_record(2, 0, "reboot", "~"),  # BOOT_TIME
            utmp_record(6, me, "LOGIN", "tty1"),  # LOGIN_PROCESS: a getty, nobody logged in
            utmp_record(7, me, "alice", "pts/0"),
            utmp_record(7, me, "alice", "pts/1"),  # same user twice
            utmp_record(7, me, "bob", "tty2"),
            utmp_record(7, DEAD_PID, "carol", "pts/2"),  # stale: the session's process is gone
            utmp_record(8, me, "", "pts/3"),  # DEAD_PROCESS
        ]
    )
    path = tmp_path / "utmp"
    path.write_bytes(data + b"\x01\x02\x03")  # a torn last record is ignored
    assert users_logged_in(utmp_paths=[path], env={"PATH": ""}) == 2
    empty = tmp_path / "empty-utmp"
    empty.write_bytes(b"")
    assert users_logged_in(utmp_paths=[empty], env={"PATH": ""}) == 0  # a utmp file, nobody in it


def test_utmp_garbage_does_not_raise(tmp_path: Path) -> None:
    path = tmp_path / "utmp"
    path.write_bytes(os.urandom(384 * 5 + 17))
    n = users_logged_in(utmp_paths=[path], env={"PATH": ""})
    assert n is None or (isinstance(n, int) and n >= 0)


def test_who_when_there_is_no_utmp(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    tool(
        bin_dir,
        "who",
        "echo 'alice    pts/0        2024-01-01 09:00 (10.0.0.2)'; "
        "echo 'alice    pts/1        2024-01-01 09:05'; echo 'bob      tty2         2024-01-01 08:00'",
    )
    env = {"PATH": str(bin_dir)}
    assert users_logged_in(utmp_paths=[tmp_path / "none"], env=env) == 2
    tool(bin_dir, "who", "true")
    assert users_logged_in(utmp_paths=[tmp_path / "none"], env=env) is None  # silence: unknown
    tool(bin_dir, "who", "exit 1")
    assert users_logged_in(utmp_paths=[tmp_path / "none"], env=env) is None


# --------------------------------------------------------------------------------------------
# Load from other processes


def _stat_line(pid: int, comm: str, utime: int, stime: int) -> str:
    # pid (comm) state ppid pgrp session tty tpgid flags minflt cminflt majflt cmajflt utime stime ...
    return f"{pid} ({comm}) R 1 {pid} {pid} 0 -1 4194304 10 0 0 0 {utime} {stime} 0 0 20 0 1 0 100 1000 10\n"


def test_other_load_subtracts_our_share(tmp_path: Path) -> None:
    hz = os.sysconf("SC_CLK_TCK")
    proc = tmp_path / "proc"
    for pid in (101, 202):
        (proc / str(pid)).mkdir(parents=True)
    (proc / "101" / "stat").write_text(_stat_line(101, "python3 (trainer) x", 1000, 500))
    (proc / "202" / "stat").write_text(_stat_line(202, "gone", 0, 0))
    clock = iter([10.0, 12.0])  # the window took 2 s

    def sleep(seconds: float) -> None:
        assert seconds == 2.0
        # trainer 101 used 3 cores' worth for 2 s; 202 exited; 303 never existed
        (proc / "101" / "stat").write_text(_stat_line(101, "python3 (trainer) x", 1000 + 4 * hz, 500 + 2 * hz))
        (proc / "202" / "stat").unlink()

    load = other_load(
        [101, 202, 303, 101],
        window=2.0,
        proc=proc,
        loadavg=lambda: (4.0, 3.0, 2.0),
        cpu_count=lambda: 4,
        sleep=sleep,
        clock=lambda: next(clock),
    )
    assert load == pytest.approx((4.0 - 3.0) / 4)


def test_other_load_is_never_negative(tmp_path: Path) -> None:
    hz = os.sysconf("SC_CLK_TCK")
    proc = tmp_path / "proc"
    (proc / "7").mkdir(parents=True)
    (proc / "7" / "stat").write_text(_stat_line(7, "t", 0, 0))
    clock = iter([0.0, 1.0])

    def sleep(seconds: float) -> None:
        (proc / "7" / "stat").write_text(_stat_line(7, "t", 2 * hz, 0))  # just started: load avg lags

    load = other_load([7], window=1.0, proc=proc, loadavg=lambda: (0.5, 0.1, 0.0),
                      cpu_count=lambda: 2, sleep=sleep, clock=lambda: next(clock))  # fmt: skip
    assert load == 0.0


def test_other_load_without_own_pids_does_not_wait() -> None:
    def no_sleep(seconds: float) -> None:
        raise AssertionError("slept without pids to measure")

    assert other_load([], loadavg=lambda: (1.5, 0, 0), cpu_count=lambda: 3, sleep=no_sleep) == 0.5


def test_other_load_of_a_real_busy_thread() -> None:
    # this process spins for the whole window, so its own share is close to one core
    import threading

    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            pass

    worker = threading.Thread(target=spin)
    worker.start()
    try:
        ticks = probes._cpu_ticks([os.getpid()], probes.PROC)
        load = other_load([os.getpid()], window=0.3)
    finally:
        stop.set()
        worker.join()
    assert os.getpid() in ticks
    assert load is not None and load >= 0


# --------------------------------------------------------------------------------------------
# Free cores (the worker's torch threads)


def _cpu_line(user: int, idle: int) -> str:
    # cpu user nice system idle iowait irq softirq steal guest guest_nice
    return f"cpu  {user} 0 0 {idle} 0 0 0 0 0 0\ncpu0 0 0 0 0 0 0 0 0 0 0\n"


def test_free_cores_are_the_cores_others_leave(tmp_path: Path) -> None:
    proc = tmp_path / "proc"
    (proc / "101").mkdir(parents=True)
    (proc / "stat").write_text(_cpu_line(1000, 1000))
    (proc / "101" / "stat").write_text(_stat_line(101, "trainer", 50, 0))

    def sleep(seconds: float) -> None:
        # 400 ticks passed on 4 cores: 100 idle, 300 busy, of which our Trainer 100
        (proc / "stat").write_text(_cpu_line(1300, 1100))
        (proc / "101" / "stat").write_text(_stat_line(101, "trainer", 150, 0))

    free = probes.free_cores([101], window=0.3, proc=proc, cpu_count=lambda: 4, sleep=sleep)
    assert free == pytest.approx(4 - 200 / 400 * 4)


def test_free_cores_unknown_is_none(tmp_path: Path) -> None:
    assert probes.free_cores(proc=tmp_path / "nothing", sleep=lambda s: None) is None
    real = probes.free_cores(window=0.05)
    assert real is not None and 0 <= real <= (os.cpu_count() or 1)


@pytest.mark.parametrize("free, cores, slots, threads", [
    (None, 2, 1, 2), (2.0, 2, 1, 2), (1.8, 2, 1, 2), (1.7, 2, 1, 1), (0.0, 2, 1, 1), (0.9, 2, 2, 1),
    (8.0, 8, 3, 2), (3.9, 16, 2, 2), (16.0, 16, 1, 16), (40.0, 16, 1, 16),
])
def test_threads_follow_the_free_cores_and_the_slots(free: float | None, cores: int, slots: int, threads: int) -> None:
    from workers.daemon import choose_threads

    assert choose_threads(free, cores, slots) == threads
