"""`vla-sct replay FILE [--summary | --dry-run]`: open a recorded episode in the Rerun viewer that
ships with rerun-sdk, print what the file holds (metadata, outcome, key events) without a viewer,
or check the file and print the viewer command. A truncated file says where it ends ("truncated
after step N, outcome unknown"); a file that is no recording gets one line and exit status 1."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from sct_core.recording.entities import camera_entity
from sct_core.recording.reader import Recording, RecordingError, read_recording


@dataclass(frozen=True)
class ReplayConfig:
    """Open or summarise one recorded episode."""

    file: tyro.conf.Positional[Path]
    """the `.rrd` file written by the recorder (see `recordings/`)"""
    summary: bool = False
    """print metadata, outcome and key events read back from the file; no viewer"""
    dry_run: bool = False
    """check the file (one line: complete or where it is truncated) and print the viewer command
    instead of running it; exit status 1 if the file is truncated or no recording"""

    def __post_init__(self) -> None:
        path = Path(self.file)
        if path.suffix != ".rrd":
            raise ValueError(f"file must be a .rrd recording, got {str(path)!r}")
        if not path.is_file():
            raise ValueError(f"file does not exist: {str(path)!r}")


def viewer_command(path: Path) -> list[str]:
    """The viewer that ships with rerun-sdk: the `rerun` script next to this Python, else
    `python -m rerun`. Its gRPC server (for SDKs that stream to it) is bound to 127.0.0.1,
    not to every interface as by default."""
    script = Path(sys.executable).with_name("rerun")
    launcher = [str(script)] if script.is_file() else [sys.executable, "-m", "rerun"]
    return [*launcher, "--bind", "127.0.0.1", str(path)]


def _fmt(x: float) -> str:
    return "-" if np.isnan(x) else f"{x:.3f}"


def _camera(rec: Recording, name: str) -> str:
    """`agentview (AV1 video)`: how the camera is stored, as read from the file."""
    entity = camera_entity(name)
    if entity in rec.videos:
        return f"{name} ({rec.videos[entity][0].upper().replace('H264', 'H.264')} video)"
    return f"{name} (JPEG)" if entity in rec.images else f"{name} (no frames)"


def summarize(rec: Recording) -> str:
    """Human-readable summary of one recording."""
    lines = [f"recording {rec.path}", f"  recording id  {rec.recording_id}"]
    meta = rec.meta or {}
    if meta:
        task = meta["task"]
        lines += [
            f"  task          {meta['suite']} #{task['task_id']} {task['name']}: {task['instruction']}",
            f"  env           {meta['env']}, init state {meta['init_state']}, seed {meta['seed']}",
            f"  protocol      {meta['protocol']}, modules {meta['modules']}",
            f"  cameras       {', '.join(_camera(rec, c) for c in meta.get('cameras', [])) or '-'}",
        ]
        if meta.get("config"):
            cfg = ", ".join(f"{k}={v}" for k, v in sorted(meta["config"].items()))
            lines.append(f"  config        {cfg}")
    span = f"{rec.num_steps} steps"
    if rec.num_steps:
        span += f" (step {rec.steps[0]}..{rec.steps[-1]}, sim time {rec.sim_time[-1]:.2f} s)"
    lines.append(f"  logged        {span}")
    out = rec.outcome
    if rec.truncation:
        lines.append(f"  file          {rec.truncation}")
    if out is None:
        lines.append("  outcome       unknown: the file has no end-of-episode record")
    else:
        lines.append(
            f"  outcome       {out['outcome']} after {out['steps']} steps;"
            f" self-stopped {out['self_stopped']}, early stop {out['early_stop']},"
            f" gate activated {out['gate_activated']},"
            f" perturbed steps {out['perturbed_steps']}, wall time {out['wall_time_s']:.1f} s"
        )
        if out.get("error"):
            lines.append(f"  error         {out['error']}")
    if rec.num_steps:
        last = {name: _fmt(values[-1]) for name, values in rec.series.items()}
        lines.append(
            f"  last step     quality {last['scores/quality/quality']}"
            f" (threshold {last['scores/quality/threshold']}),"
            f" termination best {last['termination/score/best_score']} (tau {last['termination/score/tau']})"
        )
    lines.append(f"  events        {len(rec.events)}")
    lines += [f"    step {e.step:>4}  {e.level:<5}  {e.text}" for e in rec.events]
    return "\n".join(lines)


def check(rec: Recording) -> str:
    """One line: the file holds the whole episode, or where and why it is truncated."""
    if rec.truncation:
        return f"{rec.path}: {rec.truncation}"
    return f"{rec.path}: complete, {rec.num_steps} steps, outcome {rec.outcome['outcome']}"


def main(argv: list[str], prog: str) -> int:
    cfg = tyro.cli(ReplayConfig, args=argv, prog=prog)  # a missing or non-.rrd FILE exits 2
    if cfg.summary or cfg.dry_run:
        try:
            rec = read_recording(cfg.file)
        except RecordingError as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return 1
    if cfg.summary:
        print(summarize(rec))
        return 0
    cmd = viewer_command(Path(cfg.file))
    if cfg.dry_run:
        print(check(rec), file=sys.stderr)
        print(" ".join(cmd))
        return 1 if rec.truncation else 0
    return subprocess.call(cmd)
