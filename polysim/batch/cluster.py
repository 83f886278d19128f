"""Dask executor: the same items on a ``dask.distributed`` cluster whose workers share the output
folder. The scheduler reruns the items of a worker that dies on another one; the cache's
rename-into-place commit makes a second finisher of the same item a no-op, so nothing is written
twice and nothing half-written is ever seen. Timeouts and memory caps are the cluster's own
(``dask worker --memory-limit``, ``--lifetime``), not polysim's."""

from __future__ import annotations

from typing import Callable

from polysim.batch.work import failure, run_item, warm_up


def _run(task: tuple, work: Callable) -> dict:
    warm_up()
    path, name, options, outdir, key = task
    try:
        return work(path, name, options, outdir, key)
    except MemoryError:
        return failure(name, path, key, "memory", "out of memory")
    except Exception as exc:  # a bug on one input must not stop the batch
        return failure(name, path, key, "crash", f"{type(exc).__name__}: {exc}")


def run_dask(tasks: list[tuple], scheduler: str, on_done: Callable[[int, dict], None],
             work: Callable = run_item) -> None:
    """Run ``tasks`` on the cluster at ``scheduler``; ``on_done(index, record)`` once per task."""
    from distributed import Client, as_completed

    from polysim.errors import PolysimError

    try:
        client = Client(scheduler, timeout=30, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise PolysimError(f"--scheduler {scheduler}: cannot connect ({exc})") from exc
    try:
        futures = {client.submit(_run, task, work, key=f"polysim-{task[4]}-{task[1]}", pure=False, retries=1): i
                   for i, task in enumerate(tasks)}
        for future in as_completed(list(futures), loop=client.loop):
            index = futures[future]
            try:
                record = future.result()
            except Exception as exc:  # the task failed on every worker it was given
                path, name, _, _, key = tasks[index]
                record = failure(name, path, key, "crash", f"{type(exc).__name__}: {exc}")
            record["attempts"] = None
            on_done(index, record)
    finally:
        client.close()
