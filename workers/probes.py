"""Reading an `Observation` on Linux: the impure half of availability.

`read_observation(own_pids, paused)` asks the machine three questions and never raises; a
question it cannot answer comes back as None, which the policies in `workers.idle` treat as
"busy" (see there). Every probe is safe on a machine without the tools it tries (CI has none).

* **Who is logged in** -- `users_logged_in`: the USER_PROCESS records of ``/run/utmp`` (entries
  whose process is gone are stale and skipped), else the output of ``who``; distinct user names.
  No utmp file and nothing from ``who`` is None, not 0: containers and some systemd-only
  distributions keep no utmp at all, and "nobody" cannot be told from "not recorded".
* **Seconds since keyboard/mouse input** -- `seconds_since_input`, first answer wins:
  ``xprintidle`` on an X11 session (skipped on Wayland, where it sees only X clients); GNOME's
  Mutter IdleMonitor over the session D-Bus with ``gdbus`` or ``dbus-send`` (GNOME on Wayland or
  X11; needs the desktop user's session bus, so the worker must run as that user); the access
  times of ``/dev/input/*`` (only devices whose access time has moved since the device node last
  changed count -- most kernels never update it, and a stale time must not read as "idle since
  boot"); else None. The robust answer is a small agent running inside each desktop user's
  session that reports idle time to the worker, as BOINC's redesign proposes (BOINC#5226) and
  HTCondor's ``condor_kbdd`` does for X; until ANGEL has one, expect None on KDE/wlroots Wayland.
* **Load from other processes** -- `other_load`: the 1-minute load average minus the cores
  ANGEL's own processes used, divided by the core count (HTCondor's ``NonCondorLoadAvg``).
  Our share is the growth of utime + stime in ``/proc/<pid>/stat`` over a short `window`.
  The two clocks differ: the load average is smoothed over about a minute, our share is
  instantaneous, so just after Trainers start the estimate is low (clamped at 0) and just after
  they are suspended it stays high for a minute while the average decays. Load counts runnable
  and uninterruptible (disk-waiting) threads, so heavy I/O counts as load; inside a container it
  is the host's.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import struct
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from datetime import datetime
from pathlib import Path

from workers.idle import Observation

__all__ = [
    "INPUT_DIR",
    "PROC",
    "UTMP_PATHS",
    "free_cores",
    "input_devices_idle_seconds",
    "mutter_idle_seconds",
    "other_load",
    "read_observation",
    "seconds_since_input",
    "users_logged_in",
    "xprintidle_seconds",
]

log = logging.getLogger(__name__)

UTMP_PATHS: tuple[Path, ...] = (Path("/run/utmp"), Path("/var/run/utmp"))
INPUT_DIR = Path("/dev/input")
PROC = Path("/proc")

TOOL_TIMEOUT = 2.0  # seconds any one external tool may take
_USER_PROCESS = 7  # utmp ut_type of a normal login
# struct utmp on Linux/glibc (x86-64, aarch64; 32-bit time fields for compatibility): ut_type,
# pad, ut_pid, ut_line[32], ut_id[4], ut_user[32], ut_host[256], ut_exit, ut_session, ut_tv,
# ut_addr_v6[4], reserved[20] = 384 bytes.
_UTMP = struct.Struct("=h2xi32s4s32s256shhi2i4i20s")
_UINT64 = re.compile(r"\buint64\s+(\d+)")
_MUTTER = ("org.gnome.Mutter.IdleMonitor", "/org/gnome/Mutter/IdleMonitor/Core")


# --------------------------------------------------------------------------------------------
# Logged-in users


def users_logged_in(
    *, utmp_paths: Sequence[Path] = UTMP_PATHS, env: Mapping[str, str] | None = None, proc: Path = PROC
) -> int | None:
    """Distinct users with a live login session (utmp, else ``who``); None when unknown."""
    try:
        return _users_logged_in(utmp_paths, os.environ if env is None else env, proc)
    except Exception:  # a probe must never take the worker down; unknown is a valid answer
        log.debug("users_logged_in failed", exc_info=True)
        return None


def _users_logged_in(utmp_paths: Sequence[Path], env: Mapping[str, str], proc: Path) -> int | None:
    for path in utmp_paths:
        try:
            data = path.read_bytes()
        except OSError:
            continue
        return len(_utmp_users(data, proc))  # a utmp file exists: an empty one means nobody
    # No utmp: `who` may still know (coreutils built with systemd reads logind), but its
    # silence cannot be told from "no records", so nothing from it is unknown, not 0.
    out = _run("who", [], env)
    users = {line.split()[0] for line in (out or "").splitlines() if line.split()}
    return len(users) if users else None


def _utmp_users(data: bytes, proc: Path) -> set[str]:
    users: set[str] = set()
    check_pids = proc.is_dir()
    for offset in range(0, len(data) - _UTMP.size + 1, _UTMP.size):
        ut_type, pid, _line, _id, raw_user, *_ = _UTMP.unpack_from(data, offset)
        if ut_type != _USER_PROCESS:
            continue
        user = raw_user.split(b"\0", 1)[0].decode("utf-8", "replace").strip()
        if not user:
            continue
        if check_pids and pid > 0 and not (proc / str(pid)).exists():
            continue  # the session's process is gone: a stale record
        users.add(user)
    return users


# --------------------------------------------------------------------------------------------
# Seconds since keyboard / mouse input


def seconds_since_input(
    *,
    env: Mapping[str, str] | None = None,
    now: float | None = None,
    input_dir: Path = INPUT_DIR,
    timeout: float = TOOL_TIMEOUT,
) -> float | None:
    """Seconds since the last keyboard/mouse input, from the first source that answers, or None."""
    environ = os.environ if env is None else env
    for source in (xprintidle_seconds, mutter_idle_seconds):
        value = source(env=environ, timeout=timeout)
        if value is not None:
            return value
    return input_devices_idle_seconds(now=now, input_dir=input_dir)


def xprintidle_seconds(*, env: Mapping[str, str] | None = None, timeout: float = TOOL_TIMEOUT) -> float | None:
    """X11 idle time from ``xprintidle`` (milliseconds); None off X11 or without the tool."""
    try:
        environ = os.environ if env is None else env
        if not environ.get("DISPLAY") or _is_wayland(environ):
            return None
        out = _run("xprintidle", [], environ, timeout)
        return None if out is None else _milliseconds(out.strip())
    except Exception:  # never raise: see users_logged_in
        log.debug("xprintidle failed", exc_info=True)
        return None


def mutter_idle_seconds(*, env: Mapping[str, str] | None = None, timeout: float = TOOL_TIMEOUT) -> float | None:
    """GNOME Mutter's IdleMonitor over the session D-Bus (``gdbus``, else ``dbus-send``)."""
    try:
        environ = os.environ if env is None else env
        bus = _session_bus(environ)
        if bus is None:  # no session bus: calling would only make the tools try to autolaunch one
            return None
        environ = {**environ, "DBUS_SESSION_BUS_ADDRESS": bus}
        dest, path = _MUTTER
        method = f"{dest}.GetIdletime"
        seconds, millis = str(max(1, round(timeout))), str(max(1, round(timeout * 1000)))
        calls = (
            ("gdbus", ["call", "--session", "--timeout", seconds, "--dest", dest, "--object-path", path, "--method", method]),
            ("dbus-send", ["--session", "--print-reply", f"--reply-timeout={millis}", f"--dest={dest}", path, method]),
        )
        for tool, args in calls:
            out = _run(tool, args, environ, timeout)
            match = _UINT64.search(out or "")
            if match is not None:
                return _milliseconds(match.group(1))
        return None
    except Exception:  # never raise: see users_logged_in
        log.debug("Mutter IdleMonitor failed", exc_info=True)
        return None


def input_devices_idle_seconds(*, now: float | None = None, input_dir: Path = INPUT_DIR) -> float | None:
    """Seconds since the newest access of a keyboard/mouse device node, where that is kept.

    Only ``event*``, ``mouse*`` and ``mice`` count, and only a device whose access time is
    later than its last inode change: the kernel's input drivers mostly never touch the access
    time, and a time frozen at boot would otherwise read as "idle for days". Reading the nodes'
    times needs no permission on the devices themselves.
    """
    try:
        newest: float | None = None
        for entry in input_dir.iterdir():
            name = entry.name
            if not (name.startswith("event") or name.startswith("mouse") or name == "mice"):
                continue
            try:
                st = entry.stat()
            except OSError:
                continue
            if st.st_atime <= st.st_ctime:
                continue  # never accessed since created or re-permissioned: no evidence
            newest = st.st_atime if newest is None else max(newest, st.st_atime)
        if newest is None:
            return None
        return max(0.0, (time.time() if now is None else now) - newest)
    except Exception:  # never raise: see users_logged_in
        log.debug("input device times unreadable", exc_info=True)
        return None


def _is_wayland(env: Mapping[str, str]) -> bool:
    return env.get("XDG_SESSION_TYPE", "").lower() == "wayland" or bool(env.get("WAYLAND_DISPLAY"))


def _session_bus(env: Mapping[str, str]) -> str | None:
    address = env.get("DBUS_SESSION_BUS_ADDRESS")
    if address:
        return address
    runtime = env.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime, "bus").is_socket():
        return f"unix:path={Path(runtime, 'bus')}"
    return None


def _milliseconds(text: str) -> float | None:
    if not text.isdigit():
        return None
    return int(text) / 1000.0


# --------------------------------------------------------------------------------------------
# Load from processes other than ours


def other_load(
    own_pids: Iterable[int] = (),
    *,
    window: float = 0.5,
    proc: Path = PROC,
    loadavg: Callable[[], tuple[float, float, float]] = os.getloadavg,
    cpu_count: Callable[[], int | None] = os.cpu_count,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> float | None:
    """(1-minute load average - cores used by `own_pids`) / cores, at least 0; None if unknown.

    Our share is measured over `window` seconds (this call sleeps that long when `own_pids`
    is not empty). Pass every process whose CPU is ANGEL's -- the Trainers; children they
    start are not followed.
    """
    try:
        pids = sorted({int(p) for p in own_pids})
        own = 0.0
        if pids and window > 0:
            t0, before = clock(), _cpu_ticks(pids, proc)
            sleep(window)
            t1, after = clock(), _cpu_ticks(pids, proc)
            if t1 > t0:
                ticks = sum(after[p] - before[p] for p in before.keys() & after.keys())
                own = max(0.0, ticks / os.sysconf("SC_CLK_TCK") / (t1 - t0))
        load = float(loadavg()[0])
        cores = cpu_count() or 1
        if math.isnan(load):
            return None
        return max(0.0, load - own) / cores
    except Exception:  # never raise: see users_logged_in
        log.debug("other_load failed", exc_info=True)
        return None


def _stat_ticks(proc: Path) -> tuple[int, int]:
    """(all, idle) clock ticks of every core since boot, from /proc/stat's ``cpu`` line."""
    fields = [int(x) for x in (proc / "stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return sum(fields[:8]), idle  # guest time is already in user time


def free_cores(
    own_pids: Iterable[int] = (),
    *,
    window: float = 0.3,
    proc: Path = PROC,
    cpu_count: Callable[[], int | None] = os.cpu_count,
    sleep: Callable[[float], None] = time.sleep,
) -> float | None:
    """Cores not used by other processes now: all cores minus what the machine computed over
    ``window`` seconds, not counting ``own_pids`` (ANGEL's Trainers and this process). None if
    unknown. Unlike the load average (a minute's mean) it sees a job that started a second ago.
    """
    try:
        cores = cpu_count() or 1
        pids = sorted({int(p) for p in own_pids} | {os.getpid()})
        all0, idle0 = _stat_ticks(proc)
        own0 = _cpu_ticks(pids, proc)
        sleep(window)
        all1, idle1 = _stat_ticks(proc)
        own1 = _cpu_ticks(pids, proc)
        if all1 <= all0:
            return None
        busy = (all1 - all0) - (idle1 - idle0)
        own = sum(own1[p] - own0[p] for p in own0.keys() & own1.keys())
        other = max(0, busy - own) / (all1 - all0) * cores
        return max(0.0, cores - other)
    except Exception:  # never raise: see users_logged_in
        log.debug("free_cores failed", exc_info=True)
        return None


def _cpu_ticks(pids: Iterable[int], proc: Path) -> dict[int, int]:
    """utime + stime (clock ticks, all threads) of each pid that can be read."""
    ticks: dict[int, int] = {}
    for pid in pids:
        try:
            text = (proc / str(pid) / "stat").read_text()
            # "pid (comm) state ppid ..." -- comm may hold spaces and ')', so split after the last ')'
            fields = text[text.rindex(")") + 2 :].split()
            ticks[pid] = int(fields[11]) + int(fields[12])  # fields 14 and 15 of proc(5)
        except (OSError, ValueError, IndexError):
            continue
    return ticks


# --------------------------------------------------------------------------------------------
# All together


def read_observation(
    own_pids: Iterable[int] = (),
    paused: bool = False,
    *,
    window: float = 0.5,
    env: Mapping[str, str] | None = None,
) -> Observation:
    """One `Observation` of this machine now; never raises (unknowns are None).

    `own_pids` are ANGEL's Trainer processes (their CPU is not "other load"); `paused` is the
    owner's ``angel worker pause`` flag, which the caller knows. Takes about `window` seconds
    when `own_pids` is not empty, plus at most a few tool timeouts.
    """
    load = other_load(own_pids, window=window)
    users = users_logged_in(env=env)
    idle = seconds_since_input(env=env)
    return Observation(
        now=time.time(),
        local_time=datetime.now(),
        users_logged_in=users,
        seconds_since_input=idle,
        other_load=load,
        paused=bool(paused),
    )


def _run(tool: str, args: list[str], env: Mapping[str, str], timeout: float = TOOL_TIMEOUT) -> str | None:
    """stdout of `tool` found on env's PATH, or None if missing, failing, or too slow."""
    exe = shutil.which(tool, path=env.get("PATH", os.defpath))
    if exe is None:
        return None
    try:
        done = subprocess.run(
            [exe, *args],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            encoding="utf-8",
            errors="replace",
            env=dict(env),
            timeout=timeout,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout if done.returncode == 0 else None
