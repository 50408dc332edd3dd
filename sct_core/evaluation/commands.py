"""`vla-sct eval` (the paper's Table 1 / Table 2) and `vla-sct sweep` (Fig. 3).

    vla-sct eval --suite all --episodes-per-task 5 --modules ablation --protocol self-stop --out results/x
    vla-sct sweep --param quality_threshold --values 0.55,0.65,0.75,0.85,0.95 --out results/sweep

Every row (an ablation row or a sweep value) runs the same episodes (same tasks, initial states
and seeds) starting from the same memory: the loaded `--memory` file, the demos of `--memory-demos`
(`sct_core.demo_memory`), plus the warm-up episodes of the bare policy on initial states disjoint
from the evaluated ones (taken from the end of each task's list). Unless `--frozen-memory`, each
row then learns online from its own successes.

Exit status of `eval` and `sweep` (every non-zero one comes with one line on stderr, its last):

    0    the run finished and every episode has a result (success or failure)
    1    the run could not go on: the output folder is in use, its episodes.jsonl has a damaged
         line, the first episodes all failed the same way (--fail-fast), a write failed
    2    a usage or set-up mistake, found before the first episode (a flag, the policy, a file)
    3    the run finished, but some episodes ended in error; re-running the command runs them again
    128+N  stopped by signal N (130: SIGINT, 143: SIGTERM); re-running resumes
"""

from __future__ import annotations

import sys

import tyro
from tqdm import tqdm

from sct_core.atomic import atomic_write_text
from sct_core.config import TUNABLES, SCTConfig, config_to_dict, get_path, replace_path, with_modules
from sct_core.errors import VlaSctError, command
from sct_core.evaluation.backends import make_backend
from sct_core.evaluation.control_rows import control_names, control_rows, random_stop_pass
from sct_core.evaluation.counterfactual import (
    counterfactual_stats,
    counterfactual_to_json,
    with_counterfactual_table,
)
from sct_core.evaluation.eval_config import EvalConfig, SweepConfig
from sct_core.evaluation.eval_plan import (
    check_setup,
    copy_memory,
    eval_inits,
    jobs_of,
    run_settings,
    tasks_of,
    warmup_inits,
    with_demos,
)
from sct_core.evaluation.interruption import FailFast, Interrupted, on_signals, signals_ignored
from sct_core.evaluation.lock import OutputLock
from sct_core.evaluation.paired import paired_stats, paired_table, paired_to_json
from sct_core.evaluation.results import ResultsStore
from sct_core.evaluation.rounds import RowRun, latest_per_episode
from sct_core.evaluation.sweep_plot import sweep_plot
from sct_core.evaluation.tables import aggregate, detail_table, stats_to_json, table1
from sct_core.evaluation.traces import TRACE_PARTS, TRACES_FILE, merge_traces
from sct_core.memory import ExperienceMemory
from sct_core.warmup import WARMUP_PROTOCOL, bare_config


def run_rows(
    cfg: EvalConfig, rows: list[tuple[str, str, SCTConfig, dict]]
) -> tuple[list[dict], ExperienceMemory]:
    """Warm-up, then every row (name, modules, SCT settings, extra JSONL fields) from the warm-up
    memory; returns the evaluated episodes' JSONL lines (latest per episode) and the last row's
    memory."""
    run = cfg.run
    store = ResultsStore(cfg.out)
    store.read_episodes()  # a damaged results file stops the run before anything is written
    memory = ExperienceMemory.load(run.memory) if run.memory else ExperienceMemory()
    per_suite = tasks_of(cfg)
    bare = bare_config(run.sct)
    warm = jobs_of(cfg, per_suite, "warmup", "none", bare, WARMUP_PROTOCOL, warmup_inits(cfg), "none")
    warm = warm if run.warmup_episodes else []
    parts = cfg.out / TRACE_PARTS
    row_jobs = [
        (
            name,
            jobs_of(cfg, per_suite, name, modules, sct, run.protocol, eval_inits(cfg), run.record, parts),
            extra,
        )
        for name, modules, sct, extra in rows
    ]
    memory, demos = with_demos(cfg, per_suite, memory)  # --memory-demos (before the warm-up)
    check_setup(cfg, rows, per_suite, memory)
    backend = make_backend(cfg.backend, cfg.workers, cfg.ray_address)  # an unreachable cluster too
    try:
        # after the job lists: bad arguments leave no trace
        store.check_settings(run_settings(cfg, rows, demos))
    except BaseException:
        backend.close()
        raise
    total = len(warm) + sum(len(j) for _, j, _ in row_jobs)
    parts.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=total, desc="episodes", unit="ep", dynamic_ncols=True)
    fail_fast = FailFast(cfg.fail_fast)

    def progress(row: str):
        seen = {"n": 0, "ok": 0}

        def on_result(line: dict, fresh: bool) -> None:
            seen["n"] += 1
            seen["ok"] += line["outcome"] == "success"
            if line["outcome"] == "error":
                tqdm.write(f"error in {line['episode_id']}: {line['error']}", file=sys.stderr)
            bar.set_postfix_str(f"{row}: {seen['ok']}/{seen['n']} ok")
            bar.update(1)
            if fresh:
                fail_fast.see(line)

        return on_result

    keep = cfg.keep_errors
    try:
        with on_signals():
            if warm:
                bar.set_description("warm-up")
                warm_run = RowRun("warmup", warm, store, cfg.round_size, keep_errors=keep)
                before = store.load_checkpoint("warmup")[1]
                memory = warm_run.run(memory, backend, progress("warmup"))
                if before is not None and before != memory:  # re-run errors changed it: the rows
                    for name, _, _ in row_jobs:  # ran on the old one, so each runs again from its start
                        if store.checkpoint_state(name):
                            store.save_checkpoint(name, 0, memory, redo=True)
            last = memory
            for name, jobs, extra in row_jobs:
                bar.set_description(str(name))
                run = RowRun(name, jobs, store, cfg.round_size, cfg.frozen_memory, extra, keep)
                last = run.run(copy_memory(memory), backend, progress(name))
    except BaseException as exc:
        with signals_ignored():  # a second Ctrl+C must not interrupt stopping the workers
            bar.close()
            backend.close(kill=True)
        if isinstance(exc, Interrupted):
            ids = {(j.row, j.episode_id) for j in [*warm, *(j for _, js, _ in row_jobs for j in js)]}
            kept = [e for e in latest_per_episode(store.read_episodes()) if e["outcome"] != "error"]
            saved = {(e.get("row"), e["episode_id"]) for e in kept} & ids
            exc.saved = f"{len(saved)}/{total}"
        raise
    bar.close()
    backend.close()
    merge_traces(parts, cfg.out / TRACES_FILE)
    names = {name for name, _, _, _ in rows}
    return [e for e in latest_per_episode(store.read_episodes()) if e["row"] in names], last


def _write_outputs(cfg: EvalConfig, argv: list[str], prog: str, episodes, stats, tables: str) -> None:
    store = ResultsStore(cfg.out)
    command = " ".join([prog, *argv])
    paired = paired_stats(episodes)  # each row vs the baseline row (none), when it ran
    tables = f"{tables}\n\n{paired_table(paired)}" if paired else tables
    tables = with_counterfactual_table(tables, episodes)
    errors = [f"{e['episode_id']}: {e['error']}" for e in episodes if e["outcome"] == "error"]
    store.write_summary(
        {
            "command": command,
            "env": cfg.run.env,
            "suites": list(cfg.run.suites()),
            "protocol": cfg.run.protocol,
            "policy": cfg.run.policy.name,
            "episodes_per_task": cfg.episodes_per_task,
            "first_state": cfg.first_state,
            "warmup_episodes_per_task": cfg.run.warmup_episodes,
            "round_size": cfg.round_size,
            "frozen_memory": cfg.frozen_memory,
            "episodes": len(episodes),
            "errors": errors,
            "sct": config_to_dict(cfg.run.sct),
            "rows": stats_to_json(stats),
            "paired": paired_to_json(paired),
            "counterfactual": counterfactual_to_json(counterfactual_stats(episodes)),
        }
    )
    atomic_write_text(cfg.out / "results.md", f"Command: `{command}`\n\n{tables}\n")
    print(tables)


def _parse(cls, argv, prog):
    try:
        return tyro.cli(cls, args=argv, prog=prog)
    except ValueError as exc:  # __post_init__ checks: show the message, not a traceback
        print(f"{prog}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def execute(cfg: EvalConfig, rows, argv: list[str], prog: str, tables_of) -> int:
    """Run the rows (under the output folder's lock), write summary.json and results.md
    (`tables_of(episodes) -> (stats, markdown)`), then save the memory. Every way this stops
    early is one line on stderr and a non-zero exit; what was written stays for a resume."""
    try:
        with OutputLock(cfg.out, command=prog):
            episodes, last = run_rows(cfg, rows)
            episodes += random_stop_pass(cfg, episodes, run_rows)
            stats, tables = tables_of(episodes)
            _write_outputs(cfg, argv, prog, episodes, stats, tables)
            if cfg.save_memory:
                last.save(cfg.save_memory)
    except VlaSctError:
        raise  # a folder in use, a damaged episodes.jsonl, a stopped run, a set-up mistake: `command`
    except ValueError as exc:  # a plain ValueError: a bad flag value found while setting up
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. --save-memory's disk filled up after the summary was written
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    except Interrupted as exc:
        saved = getattr(exc, "saved", "0/0")
        print(f"interrupted: {saved} episodes saved, re-run the same command to resume", file=sys.stderr)
        return 128 + exc.signum
    return _errors_exit(cfg, episodes, prog)


def _errors_exit(cfg: EvalConfig, episodes: list[dict], prog: str) -> int:
    """0, or 3 with a last line saying how many episodes (warm-up included) ended in error."""
    warm = [e for e in latest_per_episode(ResultsStore(cfg.out).read_episodes()) if e["row"] == "warmup"]
    errors = sum(e["outcome"] == "error" for e in [*warm, *episodes])
    if not errors:
        return 0
    how = (
        "--keep-errors kept them: re-run without --keep-errors to run them again"
        if cfg.keep_errors
        else "re-run the same command to run them again"
    )
    print(
        f"{prog}: {errors} of {len(warm) + len(episodes)} episodes ended in error (their messages: "
        f"{cfg.out / 'episodes.jsonl'}); {how}",
        file=sys.stderr,
    )
    return 3


@command
def eval_main(argv: list[str], prog: str = "vla-sct eval") -> int:
    cfg = _parse(EvalConfig, argv, prog)
    names = list(cfg.run.module_rows())
    rows = [(name, name, with_modules(cfg.run.sct, name), {}) for name in names]
    rows += control_rows(cfg.run.sct, control_names(cfg.controls))

    def tables_of(episodes):
        stats = aggregate(episodes, baseline="none" if "none" in names else None)
        return stats, f"{table1(stats)}\n\n{detail_table(stats)}"

    return execute(cfg, rows, argv, prog, tables_of)


def resolve_param(param: str) -> str:
    """A tunable's short name (`alpha`) or a dotted config path (`perturbation.alpha`)."""
    path = TUNABLES[param].path if param in TUNABLES else param
    get_path(SCTConfig(), path)  # raises with the unknown name
    return path


def parse_values(values: tuple[str, ...]) -> list[float]:
    out = []
    for chunk in values:
        for v in chunk.split(","):
            if v.strip():
                try:
                    out.append(float(v))
                except ValueError:
                    raise ValueError(f"--values must be numbers, got {v!r}") from None
    if not out:
        raise ValueError("--values is empty")
    return out


@command
def sweep_main(argv: list[str], prog: str = "vla-sct sweep") -> int:
    cfg = _parse(SweepConfig, argv, prog)
    try:
        path = resolve_param(cfg.param)
        values = parse_values(cfg.values)
        if cfg.run.modules == "ablation":
            raise ValueError("--modules ablation is for `eval`; a sweep varies one config field")
        modules = cfg.run.modules
        base = with_modules(cfg.run.sct, modules)
        rows = [
            (f"{cfg.param}={v:g}", modules, replace_path(base, path, v), {"param": path, "value": v})
            for v in values
        ]
    except ValueError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2

    def tables_of(episodes):
        stats = aggregate(episodes, baseline=None)
        pooled = {s.row: s for s in stats if s.suite == "average"}
        order = [name for name, _, _, _ in rows]
        plot = sweep_plot(cfg.param, values, [pooled[r] for r in order], cfg.out / "sweep.png")
        label = cfg.param
        return stats, f"{table1(stats, label)}\n\n{detail_table(stats, label)}\n\n![sweep]({plot.name})"

    return execute(cfg, rows, argv, prog, tables_of)
