"""Local executor: ``jobs`` long-lived worker processes, a per-item timeout and memory cap, one retry.

Each worker imports polysim once and then takes items one at a time over a pipe. An item that runs
past its timeout (``SIGALRM`` in the worker; the parent kills a worker that does not answer within
a grace period after it) or past the memory cap (``RLIMIT_AS``), or whose worker dies, is retried
once on a fresh worker; then it is recorded as failed and the batch goes on.
"""

from __future__ import annotations

import multiprocessing
import signal
import time
from collections import deque
from multiprocessing.connection import wait
from typing import Callable

from polysim.batch.work import TRANSIENT, failure, run_item, set_memory_cap, warm_up

#: Seconds a worker may overrun its item's timeout before the parent kills it.
GRACE = 30.0


class ItemTimeout(Exception):
    pass


def _alarm(signum, frame):
    raise ItemTimeout()


def _worker(conn, memory_mb, work: Callable) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    set_memory_cap(memory_mb)
    warm_up()
    signal.signal(signal.SIGALRM, _alarm)
    while True:
        task = conn.recv()
        if task is None:
            return
        index, (path, name, options, outdir, key), timeout = task
        if timeout:
            signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            record = work(path, name, options, outdir, key)
        except ItemTimeout:
            record = failure(name, path, key, "timeout", f"timed out after {timeout:g} s", timeout)
        except MemoryError:
            record = failure(name, path, key, "memory", "out of memory (the per-item memory cap)")
        except Exception as exc:  # a bug on one input must not stop the batch
            record = failure(name, path, key, "crash", f"{type(exc).__name__}: {exc}")
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        conn.send((index, record))


class _Slot:
    def __init__(self, context, memory_mb, work):
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_worker, args=(child, memory_mb, work), daemon=True)
        self.process.start()
        child.close()
        self.task = None  # (index, attempt, started)

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.process.kill()
        else:
            try:
                self.conn.send(None)
            except OSError:
                pass
        self.process.join()
        self.conn.close()


def run_local(tasks: list[tuple], jobs: int, timeout: float | None, memory_mb: float | None,
              on_done: Callable[[int, dict], None], work: Callable = run_item) -> None:
    """Run ``tasks`` (``(path, name, options, outdir, key)`` each) on ``jobs`` workers; call
    ``on_done(index, record)`` once per task, in completion order."""
    context = multiprocessing.get_context("spawn")
    queue = deque((i, 1) for i in range(len(tasks)))
    slots = [_Slot(context, memory_mb, work) for _ in range(max(1, min(jobs, len(tasks))))]
    remaining = len(tasks)

    def settle(index: int, attempt: int, record: dict) -> None:
        nonlocal remaining
        if record.get("kind") in TRANSIENT and attempt == 1:
            queue.appendleft((index, 2))
            return
        record["attempts"] = attempt
        remaining -= 1
        on_done(index, record)

    try:
        while remaining:
            for slot in slots:
                if slot.task is None and queue:
                    index, attempt = queue.popleft()
                    slot.task = (index, attempt, time.monotonic())
                    slot.conn.send((index, tasks[index], timeout))
            busy = [s for s in slots if s.task is not None]
            limit = None if not timeout else max(0.0, min(s.task[2] for s in busy) + timeout + GRACE - time.monotonic())
            ready = wait([s.conn for s in busy] + [s.process.sentinel for s in busy], timeout=limit)
            for i, slot in enumerate(slots):
                if slot.task is None:
                    continue
                index, attempt, started = slot.task
                path, name, _, _, key = tasks[index]
                if slot.conn in ready:
                    try:
                        _, record = slot.conn.recv()
                        slot.task = None
                        settle(index, attempt, record)
                        continue
                    except (EOFError, OSError):
                        pass
                elif slot.process.sentinel not in ready and not (
                        timeout and time.monotonic() > started + timeout + GRACE):
                    continue
                # The worker died or hung: replace it and count the attempt.
                code = slot.process.exitcode
                slot.stop(kill=True)
                slots[i] = _Slot(context, memory_mb, work)
                reason = (f"worker died (exit {code})", "crash") if code is not None else \
                    (f"timed out after {timeout:g} s (worker killed)", "timeout")
                settle(index, attempt, failure(name, path, key, reason[1], reason[0], time.monotonic() - started))
    finally:
        for slot in slots:
            slot.stop(kill=slot.task is not None)
