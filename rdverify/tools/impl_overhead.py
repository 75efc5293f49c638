"""What the JSON-lines protocol costs per call: one implementation in-process and behind ``--impl-cmd``.

    python -m rdverify.tools.impl_overhead --impl examples/paper_impl/paper_impl.py:IMPLEMENTATION \\
        --impl-cmd "python examples/jsonl_server.py" [--states 10] [--calls 200]

Both run the same attack and defense calls on ``chain(S)`` (alternating, after a warm-up), and
the medians per call are printed with their difference: the protocol's overhead (JSON encoding,
the pipe round trip, decoding).  Times are wall-clock on this machine; the numbers in
``docs/implementations.md`` were measured with this command.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

from rdverify.core.blas import limit_blas_threads
from rdverify.envs.paper import chain
from rdverify.pipelines import run_attack
from rdverify.pipelines.external import Implementation, command_implementation, load_implementation


def per_call(impl: Implementation, states: int, calls: int) -> dict[str, float]:
    """Median seconds per attack and per defend call of ``impl`` on ``chain(states)``."""
    m = chain(states)
    poisoned = run_attack("active-set", m, 0.1).poisoned_mdp
    attack, defend = impl.attack, impl.defend
    assert attack is not None and defend is not None
    attack_fn: Callable[[], object] = lambda: attack(m.P, m.R, m.sigma, m.gamma, m.target, 0.1)  # noqa: E731
    defend_fn: Callable[[], object] = lambda: defend(  # noqa: E731
        poisoned.P, poisoned.R, poisoned.sigma, poisoned.gamma, epsilon_defense=0.2)
    for _ in range(3):
        attack_fn(), defend_fn()
    times: dict[str, list[float]] = {"attack": [], "defend": []}
    for _ in range(calls):
        for name, fn in (("attack", attack_fn), ("defend", defend_fn)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(v) for name, v in times.items()}


def main(argv: list[str] | None = None) -> int:
    """Print the per-call medians in-process and through the command, and their difference."""
    p = argparse.ArgumentParser(prog="python -m rdverify.tools.impl_overhead", description=__doc__)
    p.add_argument("--impl", required=True, help="the implementation in-process (module:object)")
    p.add_argument("--impl-cmd", required=True, help="the same implementation behind the protocol")
    p.add_argument("--states", type=int, default=10)
    p.add_argument("--calls", type=int, default=200)
    args = p.parse_args(argv)
    limit_blas_threads()
    inproc = per_call(load_implementation(args.impl), args.states, args.calls)
    cmd = command_implementation(args.impl_cmd)
    piped = per_call(cmd, args.states, args.calls)
    for name in ("attack", "defend"):
        print(f"{name}: in-process {inproc[name] * 1e3:.2f} ms, --impl-cmd {piped[name] * 1e3:.2f} ms, "
              f"overhead {(piped[name] - inproc[name]) * 1e3:+.2f} ms per call "
              f"(chain({args.states}), median of {args.calls})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
