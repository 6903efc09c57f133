"""Where the members of an ensemble run: in this process, in local processes, or on a dask cluster.

The members are cut into chunks, each a contiguous run of members of one scenario that the batch
engine runs as one batch. A member's figures do not depend on which chunk it is in, nor on
where the chunk ran (every numpy operation of the batch engine works member by member), so the
results are identical whichever way the ensemble ran.

    run_ensemble(...)                            in this process, one chunk after the other
    run_ensemble(..., workers=N)                 N local processes (spawned)
    run_ensemble(..., scheduler="tcp://...")     an existing dask.distributed cluster
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pendulum_experiment.scenario import Scenario

from .batch import DIVERGENCE_BOUND, MemberResults, run_members
from .study import EnsembleError, Member

#: the largest batch: beyond it numpy's arrays leave the cache and a step gets no cheaper per member
MAX_CHUNK = 4096


@dataclass(frozen=True)
class Chunk:
    """Members `members` (contiguous, from `members[0].index`) of `scenario`, run as one batch."""

    scenario: Scenario
    members: tuple[Member, ...]
    duration: float
    divergence_bound: float = DIVERGENCE_BOUND

    @property
    def first(self) -> int:
        return self.members[0].index

    @property
    def member_steps(self) -> int:
        return len(self.members) * (self.scenario.timing.steps_for(self.duration) + 1)


def plan_chunks(scenarios: dict[str, Scenario], members: Sequence[Member], duration: float | None,
                parallel: int = 1, chunk_size: int | None = None,
                divergence_bound: float = DIVERGENCE_BOUND) -> list[Chunk]:
    """Cut `members` into chunks of one scenario each: `chunk_size` members (default: each
    scenario's members shared out over `parallel` workers in proportion, at most MAX_CHUNK)."""
    if chunk_size is not None and chunk_size < 1:
        raise EnsembleError(f"chunk size must be >= 1, got {chunk_size}")
    chunks = []
    for name, scenario in scenarios.items():
        own = [m for m in members if m.scenario == name]
        if not own:
            continue
        if chunk_size is None:
            pieces = max(1, math.ceil(parallel * len(own) / len(members)))
            size = min(MAX_CHUNK, math.ceil(len(own) / pieces))
        else:
            size = chunk_size
        run_for = scenario.duration if duration is None else duration
        for start in range(0, len(own), size):
            chunks.append(Chunk(scenario, tuple(own[start:start + size]), run_for, divergence_bound))
    return sorted(chunks, key=lambda c: c.first)


def run_chunk(chunk: Chunk, progress: Callable[[int], None] | None = None) -> tuple[int, MemberResults]:
    """Run one chunk; return (index of its first member, its results)."""
    return chunk.first, run_members(chunk.scenario, chunk.members, chunk.duration,
                                    chunk.divergence_bound, progress)


def run_ensemble(scenarios: dict[str, Scenario], members: Sequence[Member],
                 duration: float | None = None, workers: int = 1, scheduler: str | None = None,
                 chunk_size: int | None = None, divergence_bound: float = DIVERGENCE_BOUND,
                 progress: Callable[[int], None] | None = None,
                 planned: Callable[[list[Chunk]], None] | None = None) -> MemberResults:
    """Plan the chunks and run them (see the module docstring); return the results in member
    order. `planned(chunks)` is told the plan before the run starts; `progress(k)` of k more
    member-steps done: step by step here and in local processes, chunk by chunk on dask."""
    if workers < 1:
        raise EnsembleError(f"--workers must be >= 1, got {workers}")

    def plan(parallel: int) -> list[Chunk]:
        chunks = plan_chunks(scenarios, members, duration, parallel, chunk_size, divergence_bound)
        if planned is not None:
            planned(chunks)
        return chunks

    if scheduler is not None:
        parts = _run_on_dask(plan, scheduler, progress)
    else:
        chunks = plan(workers)
        if workers > 1 and len(chunks) > 1:
            parts = _run_in_processes(chunks, workers, progress)
        else:
            parts = dict(run_chunk(chunk, progress) for chunk in chunks)
    return MemberResults.concatenate([parts[first] for first in sorted(parts)])


# --- local processes: progress through one shared counter per chunk -----------------------------

_PROGRESS = None  # the shared counters, in a worker process


def _init_worker(counters) -> None:
    global _PROGRESS
    _PROGRESS = counters


def _run_counted(slot: int, chunk: Chunk) -> tuple[int, MemberResults]:
    def tell(done: int) -> None:
        _PROGRESS[slot] += done

    return run_chunk(chunk, tell)


def _run_in_processes(chunks: Sequence[Chunk], workers: int,
                      progress: Callable[[int], None] | None) -> dict[int, MemberResults]:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("spawn")  # no fork of a process with threads
    counters = context.Array("q", len(chunks), lock=False)
    told = 0
    parts = {}
    with ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=context,
                             initializer=_init_worker, initargs=(counters,)) as pool:
        pending = {pool.submit(_run_counted, slot, chunk) for slot, chunk in enumerate(chunks)}
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            for future in done:
                first, results = future.result()
                parts[first] = results
            if progress is not None:
                total = sum(counters)
                if total > told:
                    progress(total - told)
                    told = total
    return parts


# --- a dask.distributed cluster ------------------------------------------------------------------

def _run_on_dask(plan: Callable[[int], list[Chunk]], address: str,
                 progress: Callable[[int], None] | None) -> dict[int, MemberResults]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise EnsembleError("--scheduler needs dask.distributed (pip install distributed)") from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as error:
        raise EnsembleError(f"cannot reach the dask scheduler at {address}: {error}") from None
    parts = {}
    try:
        chunks = plan(max(1, sum(client.nthreads().values())))
        stamp = time.time_ns()
        futures = [client.submit(run_chunk, chunk, key=f"afsmc-ensemble-{stamp}-{chunk.first}",
                                 pure=False)
                   for chunk in chunks]
        steps = {future.key: chunk.member_steps for future, chunk in zip(futures, chunks)}
        for future in as_completed(futures):
            first, results = future.result()
            parts[first] = results
            if progress is not None:
                progress(steps[future.key])
    finally:
        client.close()
    return parts
