"""What `--prefetch-steps` saves with a policy behind a server (issue 22 item 4), side by side in
one run: the wall time per control step of an episode whose policy answers over OFT's `POST /act`
on 127.0.0.1, without and with prefetching, for several server latencies.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/remote_overlap.py \
        [--latency-ms 0 25 50 100] [--prefetch 0 1 2] [--chunk 8] [--replan 4]
        [--steps 120] [--json out.json]

The server is `vla-sct serve-policy --protocol oft`'s app serving the shipped tiny VLA
(`--chunk` actions an answer, default all 8 of its chunk as an OFT LIBERO checkpoint answers,
executed whole) in a process of its own, as a real server; `--latency-ms` adds a sleep to each answer, to
stand for a policy on another machine's GPU (whose compute would not share these 2 cores, as the
sleep does not). Each cell is the median over `--repeats` runs of the same `--steps` steps
(embedded spatial task 0, init state 0, modules none, no recording), in rotating order.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import time
from pathlib import Path

from sct_core.process_env import configure_process


def _serve(latency, port, stop, chunk_steps) -> None:
    """The server process: the tiny VLA over OFT's /act, `chunk_steps` actions an answer, each
    answer `latency.value` s late."""
    configure_process()
    from sct_core.policies.act_app import build_app
    from sct_core.policies.factory import make_policy
    from sct_core.policies.oft_protocol import decode_request
    from sct_core.policies.oft_server import ServedOft
    from sct_core.policies.openpi_server import ServedChunks
    from sct_core.policies.server import RunningServer

    policy = make_policy("tinyvla", None, suite="spatial", device="cpu")
    policy.open_loop_steps = chunk_steps.value  # answer this many of its 8 (an OFT LIBERO checkpoint: 8 of 8)
    chunks = ServedChunks(policy)
    raw = chunks.raw_chunk

    def slow(obs):
        time.sleep(latency.value)
        return raw(obs)

    chunks.raw_chunk = slow
    one = ServedOft(chunks)
    server = RunningServer(build_app(one, decode=decode_request, answer=ServedOft.answer))
    port.value = server.port
    stop.wait()
    server.stop()


def seconds_per_step(url: str, prefetch: int, steps: int, replan: int | None = None) -> tuple[float, int]:
    """Wall seconds per `Episode.step()` over `steps` steps (new episodes of the same start as
    each ends), and how many steps ran."""
    from sct_core.policies.spec import PolicySpec
    from sct_core.stack import RunSpec, build_stack

    policy = PolicySpec(name="remote-oft", url=url, prefetch_steps=prefetch, replan_steps=replan)
    spec = RunSpec(policy=policy, record="none", modules="none", max_steps=steps)
    with build_stack(spec) as stack:
        done, t0 = 0, time.perf_counter()
        while done < steps:
            episode = stack.episode(0, 0, 0)
            if episode.start() is None:
                raise RuntimeError(f"episode failed to start: {episode.result.error}")
            while not episode.done and done < steps:
                episode.step()
                done += 1
            if episode.done and episode.result.error:
                raise RuntimeError(episode.result.error)
        return (time.perf_counter() - t0) / done, done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--latency-ms", type=float, nargs="+", default=[0, 25, 50, 100])
    ap.add_argument("--prefetch", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--chunk", type=int, default=8, help="actions per answer (1-8)")
    ap.add_argument("--replan", type=int, default=None, help="--replan-steps (default: the whole answer)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    configure_process()
    from sct_core.provenance import describe, host_provenance

    ctx = multiprocessing.get_context("spawn")
    latency, port, stop = ctx.Value("d", 0.0), ctx.Value("i", 0), ctx.Event()
    chunk_steps = ctx.Value("i", args.chunk)
    child = ctx.Process(target=_serve, args=(latency, port, stop, chunk_steps), daemon=True)
    child.start()
    while port.value == 0 and child.is_alive():
        time.sleep(0.1)
    url = f"http://127.0.0.1:{port.value}"
    load0 = os.getloadavg()[0]
    cells: dict[tuple[float, int], list[float]] = {}
    try:
        seconds_per_step(url, 0, 8)  # warm-up: model, renderers, connection
        for r in range(args.repeats):
            for ms in args.latency_ms:
                latency.value = ms / 1000
                order = args.prefetch[r % len(args.prefetch) :] + args.prefetch[: r % len(args.prefetch)]
                for p in order:
                    cells.setdefault((ms, p), []).append(seconds_per_step(url, p, args.steps, args.replan)[0])
    finally:
        stop.set()
        child.join(timeout=10)
    load1 = os.getloadavg()[0]
    print(f"answers of {args.chunk} actions, --replan-steps {args.replan or 'whole answer'}")
    head = "| server latency | " + " | ".join(f"prefetch {p}" for p in args.prefetch) + " |"
    print(head)
    print("|---|" + "---:|" * len(args.prefetch))
    rows = []
    for ms in args.latency_ms:
        base = statistics.median(cells[(ms, args.prefetch[0])])
        out = []
        for p in args.prefetch:
            v = statistics.median(cells[(ms, p)])
            out.append(f"{v * 1e3:.1f} ms ({v / base:.2f}x)")
            rows.append({"latency_ms": ms, "prefetch": p, "s_per_step": v, "runs": cells[(ms, p)]})
        print(f"| {ms:g} ms | " + " | ".join(out) + " |")
    prov = host_provenance()
    print(f"\n{describe(prov)}; load average {load0:.1f} at the start, {load1:.1f} at the end")
    if args.json:
        args.json.write_text(json.dumps({"provenance": prov, "load": [load0, load1], "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
