"""Does ``torch.compile`` of the update pay on this machine? Compiled vs eager, interleaved.

Compiles ``agent.losses`` (forward and, through AOTAutograd, backward; Adam and Polyak
stay eager) of SAC and RTAC at HalfCheetah sizes and times updates of a compiled and an
eager agent in alternating rounds. Pop-Art's update counter is a Python int; with
``allow_unspec_int_on_nn_module`` it becomes symbolic, so the graphs are compiled once
(plus once when output-preserving rescaling starts), not on every update.

    python benchmarks/compile_probe.py [--threads 2] [--updates 100]

Measured 2026-12-12 on the 2-core AMD EPYC guest: with 2 threads, compile 24 s (SAC) and
17 s (RTAC), compiled 9.27 vs eager 8.07 ms (SAC) and 7.91 vs 7.55 ms (RTAC); with 1 thread
13.9 vs 11.5 ms (SAC). Compiling did not pay, so rtrl has no compile option (see
docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch._dynamo
from update_time import make_agents, make_batch  # run as a script: benchmarks/ is on the path

from rtrl.nn.runtime import keep_freed_memory

CASES = ("SAC (obs 23, RTMDP)", "RTAC merged (obs 23)")


def main() -> None:
    """Compile, warm up, measure and print."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--updates", type=int, default=100)
    args = parser.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    torch._dynamo.config.allow_unspec_int_on_nn_module = True
    eager, compiled = make_agents(torch.device("cpu")), make_agents(torch.device("cpu"))
    for name in CASES:
        batch = make_batch(eager[name].obs_dim, 256, torch.device("cpu"))
        agent = compiled[name]
        agent.losses = torch.compile(agent.losses)  # type: ignore[method-assign]
        start = time.perf_counter()
        for _ in range(12):  # past Pop-Art's start_rescale: both graphs compiled
            agent.update(batch)
        compile_s = time.perf_counter() - start
        times: dict[str, list[float]] = {"eager": [], "compiled": []}
        for _ in range(10):
            for label, model in (("eager", eager[name]), ("compiled", agent)):
                for _ in range(max(1, args.updates // 10)):
                    start = time.perf_counter()
                    model.update(batch)
                    times[label].append(time.perf_counter() - start)
        ms = {label: 1e3 * statistics.median(t) for label, t in times.items()}
        print(
            f"{name}: compile+warm-up {compile_s:.1f} s, eager {ms['eager']:.2f} ms, "
            f"compiled {ms['compiled']:.2f} ms per update ({args.threads} threads)"
        )


if __name__ == "__main__":
    main()
