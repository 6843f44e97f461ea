"""Termination signals as exceptions, and child processes that do not outlive their parent.

A process killed by SIGTERM's default action runs no ``finally`` block, so every temporary
file it was writing stays behind. The console scripts therefore turn SIGTERM (what
``kill``, ``timeout``, systemd and batch schedulers send) and SIGHUP (a closed terminal or
SSH session) into an exception, as Python already does for Ctrl-C: the same unwinding, the
same cleanup, the same exit status. SIGKILL cannot be caught; what it leaves is removed by
the next writer in the same folder (renderer.core.atomic).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

# prctl(2) option: the signal the kernel sends this process when its parent exits.
_PR_SET_PDEATHSIG = 1
# How long the unwinding after a termination signal may take before the process removes its
# temporaries and exits without it (a lock left inconsistent by the signal, a stuck library).
STOP_DEADLINE = 30.0


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread where Ctrl-C raises KeyboardInterrupt.

    A subclass of KeyboardInterrupt so that everything that already cleans up after Ctrl-C
    (and lets it propagate) does the same here.
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


_raised = False
_raised_signum: int | None = None


def _raise_once(signum: int, frame: FrameType | None) -> None:
    # A second signal while the first one's cleanup runs would cut that cleanup short.
    # (Switching to SIG_IGN here instead makes Python report a signal already on its way
    # as "ignored due to race condition".)
    global _raised, _raised_signum
    if not _raised:
        _raised = True
        _raised_signum = signum
        exit_by_deadline()
        raise Terminated(signum)


def exit_by_deadline(seconds: float | None = None) -> None:
    """Make sure this process ends within ``seconds`` (default STOP_DEADLINE) even if its
    unwinding hangs: then its child processes (encoders) are killed, its temporaries
    removed, and it exits with 1."""
    seconds = STOP_DEADLINE if seconds is None else seconds
    timer = threading.Timer(seconds, _force_exit, args=(seconds,))
    timer.daemon = True
    timer.start()


def _force_exit(seconds: float) -> None:
    from renderer.core.atomic import remove_own_temporaries

    for pid in _children():
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(Exception):
        remove_own_temporaries()
    with contextlib.suppress(OSError):
        os.write(2, f"stopping took longer than {seconds:g} s; forced exit\n".encode())
    os._exit(1)


def _children() -> list[int]:
    """Pids of this process's children (Linux /proc; none known elsewhere)."""
    pids: list[int] = []
    with contextlib.suppress(OSError):
        for task in os.scandir(f"/proc/{os.getpid()}/task"):
            with open(os.path.join(task.path, "children")) as handle:
                pids += [int(p) for p in handle.read().split()]
    return pids


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise ``Terminated`` in the main thread.

    SIGHUP is left alone when it is ignored already (``nohup``). Outside the main thread
    (where Python cannot install handlers) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _raised, _raised_signum
    _raised = False
    _raised_signum = None
    previous = {}
    for signum in (signal.SIGTERM, signal.SIGHUP):
        if signum == signal.SIGHUP and signal.getsignal(signum) == signal.SIG_IGN:
            continue
        previous[signum] = signal.signal(signum, _raise_once)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def die_with_parent(parent_pid: int, signum: int = signal.SIGTERM) -> None:
    """Have the kernel send ``signum`` to this process as soon as ``parent_pid`` exits.

    For worker processes, which must not go on with queued work once the process that
    asked for it is gone (killed, crashed). Linux's PR_SET_PDEATHSIG does it without any
    polling; where it is unavailable a daemon thread watches the parent id instead. Both
    are followed by a check, since the parent may have died before this call.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl")
    except (OSError, AttributeError):
        threading.Thread(target=_watch_parent, args=(parent_pid, signum), daemon=True,
                         name="parent watchdog").start()
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), signum)


def _watch_parent(parent_pid: int, signum: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    os.kill(os.getpid(), signum)


class StopRequests:
    """Termination signals recorded instead of raised, for code that must not be
    interrupted at an arbitrary point: a server handing its socket to an event loop.

    An exception raised by a signal handler can land anywhere: in a ``__del__`` or a
    callback from C, where Python prints it and carries on (so the signal is lost and the
    process keeps running), or between a coroutine's creation and its first step (which
    then is "never awaited"). Within this context SIGTERM, SIGINT and SIGHUP only record
    the signal and call the ``on_stop`` callbacks (e.g. telling a server to shut down);
    ``check()`` raises ``Terminated`` (or KeyboardInterrupt for SIGINT) at the points the
    caller chooses. A termination signal already raised in this process before (by
    ``terminate_as_interrupt``) counts as received.
    """

    def __init__(self) -> None:
        self.signum: int | None = _raised_signum if _raised else None
        self.on_stop: list[Callable[[], None]] = []
        self._previous: dict[int, Any] = {}

    def _record(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum
        for callback in self.on_stop:
            callback()

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
                if signum == signal.SIGHUP and signal.getsignal(signum) == signal.SIG_IGN:
                    continue
                self._previous[signum] = signal.signal(signum, self._record)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def check(self) -> None:
        """Raise now if a termination signal has come."""
        if self.signum is None:
            return
        if self.signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(self.signum)
