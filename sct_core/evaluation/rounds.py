"""Episodes in fixed rounds on a backend (`sct_core.evaluation.backends`: in-process, a local
process pool, or Ray); the jobs themselves are `sct_core.evaluation.jobs`.

Why results do not depend on the worker count: the episode list is cut into rounds of
`round_size` episodes (a number of the run, not of the machine); every episode of a round sees the
memory as it was at the start of the round, its seed comes from (suite, task, init state, base
seed) alone, and after the round the memory deltas are merged in episode order. Workers only
change how fast a round finishes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from sct_core.episode_memory import NO_PARTS
from sct_core.evaluation.jobs import EpisodeJob, task_subset
from sct_core.evaluation.results import ResultsStore, result_to_json
from sct_core.memory import ExperienceMemory


# -- rounds ------------------------------------------------------------------------------------
@dataclass
class RowRun:
    """Runs one table row's episodes in fixed rounds, with resume (see `results.ResultsStore`).

    An episode whose last line is `error` is run again on resume (unless `keep_errors`). In a round
    not merged yet that is all it takes. Once its round is merged, the rounds after it saw a memory
    without what the episode may add if it now succeeds: the row keeps the memory it had before the
    first merged round with an error (`retry_round`), and a resume restarts there and runs every
    episode from that round on again (a frozen row only re-runs its error episodes), so the row's
    results stay those of a run without the errors.
    """

    row: str
    jobs: Sequence[EpisodeJob]
    store: ResultsStore
    round_size: int
    frozen: bool = False  # memory not updated from this row's successes
    extra: dict = field(default_factory=dict)  # copied into every JSONL line (e.g. the sweep value)
    keep_errors: bool = False  # resume keeps error episodes instead of running them again

    def run(
        self,
        memory: ExperienceMemory,
        backend,
        on_result: Callable[[dict, bool], None] = lambda r, fresh: None,
    ) -> ExperienceMemory:
        """Run the row from `memory` (its start); `on_result(line, fresh)` for every episode, fresh
        False for one read back from an earlier run."""
        if self.round_size < 1:
            raise ValueError(f"round_size must be >= 1, got {self.round_size}")
        rounds_done, saved = self.store.load_checkpoint(self.row)
        state = self.store.checkpoint_state(self.row)
        memory = saved if saved is not None else memory
        done = {e["episode_id"]: e for e in self.store.read_episodes() if e.get("row") == self.row}
        redo = bool(state.get("redo"))
        retry = {k: state[k] for k in ("retry_round", "retry_file") if k in state}
        if not self.keep_errors and retry:
            rounds_done = retry.pop("retry_round")
            memory = self.store.load_memory_file(retry.pop("retry_file")) if not self.frozen else memory
            redo = not self.frozen
        chunks = [self.jobs[i : i + self.round_size] for i in range(0, len(self.jobs), self.round_size)]
        for r, chunk in enumerate(chunks):
            if r < rounds_done:
                continue
            deltas: dict[str, ExperienceMemory] = {}
            self.store.save_round_start(self.row, r, memory)  # what `vla-sct app --from` re-simulates from
            todo = []
            for job in chunk:
                prev = None if redo else done.get(job.episode_id)
                if prev is not None and prev["outcome"] == "error" and not self.keep_errors:
                    prev = None
                delta = self.store.load_pending(job.episode_id) if prev is not None else None
                # a success's delta was saved unless the row keeps none of it (frozen, or its modules
                # read no memory): only a lost delta makes the episode run again
                kept = not self.frozen and job.memory != NO_PARTS
                if prev is not None and (not kept or prev["outcome"] != "success" or delta is not None):
                    deltas[job.episode_id] = delta or ExperienceMemory()
                    done[job.episode_id] = prev
                    on_result(prev, False)
                else:
                    todo.append(job)
            items = [(job, task_subset(memory, job.task_key)) for job in todo]
            for i, (result, delta) in backend.run(items):
                job = todo[i]
                line = result_to_json(result, row=self.row, round=r, index=job.index, **self.extra)
                if not self.frozen and delta.tasks():
                    self.store.save_pending(job.episode_id, delta)
                self.store.append_episode(line)
                deltas[job.episode_id] = delta
                done[job.episode_id] = line
                on_result(line, True)
            if not retry and any(done[job.episode_id]["outcome"] == "error" for job in chunk):
                retry = {"retry_round": r, "retry_file": self.store.save_retry_memory(self.row, r, memory)}
            if not self.frozen:
                for job in chunk:  # episode order, whatever order they finished in
                    memory.merge(deltas[job.episode_id])
            self.store.save_checkpoint(self.row, r + 1, memory, redo=redo, **retry)
            self.store.drop_pending(job.episode_id for job in chunk)
        return memory


def latest_per_episode(episodes: list[dict]) -> list[dict]:
    """One line per (row, episode id), the last one written (a re-run after a lost delta wins)."""
    latest: dict[tuple, dict] = {}
    for e in episodes:
        latest[(e.get("row"), e["episode_id"])] = e
    return list(latest.values())
