"""Control rows of `vla-sct eval --controls ...`: does a module's effect come from what the
memory holds and when the detector fires, or would any perturbation / any stop do the same?

    ab-alpha0     module A+B with alpha = 0: the gate and Eq. 7's noise terms, no pull to the
                  memory's mean (compare with row ab)
    ab-shuffled   module A+B reading a memory whose actions are permuted across its entries,
                  features kept (`SCTConfig.memory_actions`; compare with row ab)
    random-stop   no module on; each episode stops with module C's measured stop rate at one of
                  C's own stop steps, drawn per episode from its seed (compare with row c)

The first two are plain config rows. The random-stop row needs C's stop rate, so it is a second
pass after the other rows, in `OUT/random-stop/` (its own resumable store), with no warm-up and a
frozen memory: with every module off nothing reads the memory, so this changes nothing but the
time. Its episodes are the same (task, init state, seed) set, so they pair with every other row.
C's rate and stop steps are pooled over the run's suites and taken from its episodes that did not
end in error.
"""

from __future__ import annotations

import dataclasses

from sct_core.config import SCTConfig, replace_path, with_modules

CONTROLS = ("ab-alpha0", "ab-shuffled", "random-stop")
# The row each control is compared with (besides the baseline), in summary.json's "paired".
REFERENCES = {"ab-alpha0": "ab", "ab-shuffled": "ab", "random-stop": "c"}
RANDOM_STOP_DIR = "random-stop"


def control_names(names: tuple[str, ...]) -> tuple[str, ...]:
    """`--controls` values ("all" = every control) as control names, validated, in CONTROLS order."""
    chosen = set(CONTROLS) if "all" in names else set(names)
    unknown = sorted(chosen - set(CONTROLS))
    if unknown:
        raise ValueError(
            f"--controls: unknown {', '.join(unknown)}; choose from {', '.join(CONTROLS)} or all"
        )
    return tuple(c for c in CONTROLS if c in chosen)


def control_rows(sct: SCTConfig, names: tuple[str, ...]) -> list[tuple[str, str, SCTConfig, dict]]:
    """The config rows (name, modules, SCT settings, extra JSONL fields) of the chosen controls
    that need no earlier results (all but random-stop)."""
    rows = []
    if "ab-alpha0" in names:
        rows.append(("ab-alpha0", "ab", replace_path(with_modules(sct, "ab"), "perturbation.alpha", 0.0), {}))
    if "ab-shuffled" in names:
        rows.append(
            ("ab-shuffled", "ab", dataclasses.replace(with_modules(sct, "ab"), memory_actions="shuffled"), {})
        )
    return [(name, modules, cfg, {**extra, "control": name}) for name, modules, cfg, extra in rows]


def stop_profile(episodes: list[dict], row: str = "c") -> tuple[float, tuple[int, ...], int]:
    """(stop rate, stop steps, episodes) of `row` over its episodes that did not end in error."""
    eps = [e for e in episodes if e["row"] == row and e["outcome"] != "error"]
    steps = tuple(sorted(int(e["steps"]) for e in eps if e["self_stopped"]))
    return (len(steps) / len(eps) if eps else 0.0), steps, len(eps)


def random_stop_row(sct: SCTConfig, episodes: list[dict]) -> tuple[str, str, SCTConfig, dict] | None:
    """The random-stop row matched to row c's stops in `episodes`; None when c never stopped
    (the row would be the baseline)."""
    rate, steps, n = stop_profile(episodes)
    if not steps:
        return None
    cfg = dataclasses.replace(with_modules(sct, "none"), random_stop_rate=rate, random_stop_steps=steps)
    return "random-stop", "none", cfg, {"control": "random-stop", "matched_to": "c", "matched_episodes": n}


def random_stop_pass(cfg, episodes: list[dict], run_rows) -> list[dict]:
    """Run the random-stop row after the others (`cfg`: the eval config, `episodes`: the first
    pass's lines, `run_rows`: `commands.run_rows`); returns its lines ([] when not asked for)."""
    if "random-stop" not in control_names(getattr(cfg, "controls", ())):
        return []
    if "c" not in {e["row"] for e in episodes}:
        raise ValueError("--controls random-stop needs row c (--modules ablation or c)")
    row = random_stop_row(cfg.run.sct, episodes)
    if row is None:
        print("random-stop control skipped: row c never stopped (it would equal the baseline)")
        return []
    second = dataclasses.replace(
        cfg,
        out=cfg.out / RANDOM_STOP_DIR,
        controls=(),
        frozen_memory=True,
        save_memory=None,
        run=cfg.run.replace(warmup_episodes=0, modules="none", memory=None),
        memory_demos=(),  # nothing reads the memory in this pass
    )
    return run_rows(second, [row])[0]
