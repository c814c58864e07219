"""A process pool for batch that survives its workers and does not outlive its parent.

concurrent.futures gives up on the whole pool when one worker dies (BrokenProcessPool); here
each worker has its own pipe, so the parent knows which item a dead worker held: that item
gets an error result, a new worker takes its place and the others go on. Workers end with
their parent: PR_SET_PDEATHSIG (Linux) sends them SIGKILL when it dies, and a watchdog thread
exits when the parent pid changes (other POSIX systems). See docs/performance.md.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import signal
import sys
import threading
from collections import deque
from multiprocessing.connection import wait
from typing import Any, Callable

PR_SET_PDEATHSIG = 1
WATCHDOG_S = 0.5


def die_with_parent(parent_pid: int) -> None:
    """Make this process end when ``parent_pid`` (its parent) ends."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes  # Linux only: prctl(PR_SET_PDEATHSIG)

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the watchdog remains
            pass
    if os.getppid() != parent_pid:  # the parent died before the prctl took effect
        os._exit(1)

    def watchdog() -> None:
        ev = threading.Event()
        while not ev.wait(WATCHDOG_S):
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watchdog, name="fieldcal-parent-watchdog", daemon=True).start()


def _worker(conn, parent_pid: int, init: Callable | None, init_args: tuple, work: Callable) -> None:
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    state = None
    try:
        state = init(*init_args) if init is not None else None
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which stops the batch
        conn.send(("init_error", _portable(exc)))
        conn.close()
        return
    conn.send(("ready", None))
    while True:
        try:
            item = conn.recv()
        except (EOFError, OSError):
            return
        if item is None:
            return
        conn.send(("done", work(item, state)))


def _portable(exc: BaseException) -> BaseException:
    """The exception itself when it pickles, else a RuntimeError with its text."""

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def run_pool(items: list, jobs: int, work: Callable[[Any, Any], Any], died: Callable[[Any, int], Any],
             init: Callable | None = None, init_args: tuple = (), on_done: Callable | None = None) -> list:
    """``work(item, state)`` for every item in ``jobs`` forked workers; results in item order.

    ``init(*init_args)`` runs once per worker and gives the ``state`` its items get (an
    unlocked key, say); an exception there stops the pool and is raised here. A worker that
    dies while it holds an item (a signal, os._exit) yields ``died(item, exitcode)`` for that
    item (exitcode -9 for SIGKILL) and is replaced. ``work`` must not raise.
    """

    ctx = mp.get_context("fork")
    me = os.getpid()
    todo = deque(range(len(items)))
    results: dict[int, Any] = {}
    live: dict = {}  # parent end of the pipe -> [process, index held or None]
    retired: list = []
    lost = 0  # workers that died before they were ready: a bound, not a retry loop

    def spawn() -> None:
        parent_end, child_end = ctx.Pipe()
        p = ctx.Process(target=_worker, args=(child_end, me, init, init_args, work), daemon=True)
        p.start()
        child_end.close()
        live[parent_end] = [p, None]

    def give(conn) -> None:
        if todo:
            k = todo.popleft()
            try:
                conn.send(items[k])
                live[conn][1] = k
            except OSError:  # the worker is gone: the item waits for another (EOF follows)
                todo.appendleft(k)
        else:  # nothing left: the worker ends
            proc, _ = live.pop(conn)
            retired.append(proc)
            try:
                conn.send(None)
            except OSError:
                pass
            conn.close()

    def finish(k: int, value) -> None:
        results[k] = value
        if on_done:
            on_done(value)

    completed = False
    try:
        for _ in range(min(jobs, len(items))):
            spawn()
        while len(results) < len(items):
            for conn in wait(list(live)):
                proc, held = live[conn]
                try:
                    kind, value = conn.recv()
                except (EOFError, OSError):
                    proc.join()
                    del live[conn]
                    conn.close()
                    if held is not None:
                        finish(held, died(items[held], proc.exitcode))
                    else:
                        lost += 1
                        if lost > 2 * jobs:
                            raise RuntimeError("batch workers keep dying before they start "
                                               f"(exit code {proc.exitcode})") from None
                    if todo and len(live) < jobs:
                        spawn()
                    continue
                if kind == "init_error":
                    raise value
                if kind == "done":
                    finish(held, value)
                give(conn)
        completed = True
    finally:
        for conn in list(live):
            try:
                conn.send(None)
            except OSError:
                pass
            conn.close()
        for proc in [p for p, _ in live.values()] + retired:
            if not completed:  # stopped (Ctrl-C, an error): busy workers are not waited for;
                proc.kill()    # the store keeps what it acknowledged, temps are cleaned later
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join()
    return [results[k] for k in range(len(items))]
