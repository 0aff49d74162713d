"""Talking to a coordinator from the command line (or a notebook): submit, status, kill, restart, wait."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from angel import protocol as P
from angel.bus import Bus, BusConfig, Unanswered, swap_session
from angel.exceptions import BusError, NoReply, UsageError

__all__ = ["Client", "DEFAULT_ENDPOINT"]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class Client:
    def __init__(self, connect: tuple[str, ...] = (DEFAULT_ENDPOINT,), timeout: float = 30.0,
                 extra: dict[str, object] | None = None, connect_timeout: float | None = None) -> None:
        """``timeout``: for each request; ``connect_timeout`` (default ``timeout``): how long to
        wait for a router to answer at all (the command line gives up after a couple of seconds)."""
        wait = timeout if connect_timeout is None else connect_timeout
        self._config = BusConfig(connect=connect, connect_timeout_ms=max(1, int(wait * 1000)), lease_ms=3000,
                                 extra=dict(extra or {}))
        self.bus = Bus(self._config)
        self.timeout = timeout
        self.unanswered = Unanswered()
        self.reopened = 0

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.bus.close()

    def _rpc(self, msg: P.Msg, timeout: float | None = None) -> bytes:
        try:
            out = self.bus.ask(P.K_COORD_RPC, msg.model_dump_json().encode(), timeout=timeout or self.timeout)
        except NoReply:
            if self.unanswered.missed(time.monotonic()):
                self._reopen()  # the next request goes out on a fresh session (see angel.bus.Unanswered)
            raise
        except BusError:
            self.unanswered.answered()
            raise
        self.unanswered.answered()
        return out

    def _reopen(self) -> None:
        try:
            self.bus, _ = swap_session(self.bus, self._config)
        except BusError:
            return  # no router now: the old session stays, and so does the retry
        self.reopened += 1

    def submit(self, path: str | Path) -> P.SubmitReply:
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise UsageError(f"{path}: cannot read ({e.strerror})") from None
        msg = P.Submit(descriptor=text, filename=str(path), base_dir=str(path.resolve().parent))
        return P.SubmitReply.model_validate_json(self._rpc(msg, timeout=max(self.timeout, 120)))

    def status(self, run_id: str | None = None, nets: bool = True, limit: int | None = None) -> P.StatusReply:
        """``limit``: at most this many net rows (running first, then the most recently updated)."""
        return P.StatusReply.model_validate_json(
            self._rpc(P.StatusRequest(run_id=run_id, nets=nets, limit=limit)))

    def kill(self, net_id: str, run_id: str | None = None) -> P.SimpleReply:
        return P.SimpleReply.model_validate_json(self._rpc(P.Kill(net_id=net_id, run_id=run_id)))

    def restart(self, net_id: str, run_id: str | None = None) -> P.SimpleReply:
        return P.SimpleReply.model_validate_json(self._rpc(P.Restart(net_id=net_id, run_id=run_id)))

    def shutdown(self) -> P.SimpleReply:
        return P.SimpleReply.model_validate_json(self._rpc(P.Shutdown()))

    def wait_for_coordinator(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.bus.alive(P.K_ALIVE_COORDINATOR, timeout=1.0):
                return
            time.sleep(0.2)
        raise BusError(f"no coordinator answered within {timeout:g} s")

    def wait(self, run_id: str, on_update: Callable[[P.StatusReply], None] | None = None,
             every: float = 0.5, timeout: float | None = None) -> P.StatusReply:
        """Poll until the run has ended, finished or failed (its row's ``state`` says which, and
        ``message`` why it failed); ``on_update`` sees every status on the way (run and worker
        rows: a poll is cheap however many nets the run has). Returns the final status, with every
        net's row."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                st = self.status(run_id, nets=False)
            except BusError:
                st = None  # the coordinator may be restarting: keep asking
            if st is not None:
                if on_update is not None:
                    on_update(st)
                runs = [r for r in st.runs if r.run_id == run_id]
                if runs and runs[0].state in ("finished", "failed"):
                    return self.status(run_id, nets=True)
            if deadline is not None and time.monotonic() > deadline:
                raise BusError(f"run {run_id} did not finish within {timeout:g} s")
            time.sleep(every)
