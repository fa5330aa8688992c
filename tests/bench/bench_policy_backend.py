"""Benchmark: one policy plan in the planning server, on onnxruntime (the default) against torch.

    .venv/bin/python tests/bench/bench_policy_backend.py               # 60 plans a backend, ours and bc
    .venv/bin/python tests/bench/bench_policy_backend.py --plans 20    # quicker

Two :class:`server.service.PlanningService` instances on the embedded default terrain with the
shipped checkpoints, one with ``policy_backend="torch"`` (the configuration before ONNX serving)
and one with the default ``"onnx"``, each with one policy thread. Plans alternate between them
(torch first on even pairs, ONNX first on odd ones), so both see the same machine load. Each plan is
``PlanningService.plan`` on a request, in process: validation, the render, the network with its
pre- and post-processing, and the reply. Reported: the server's ``inference_ms`` (the network
with its processing), ``render_ms``, and the caller's latency, as medians and mean +- std; the
ratio torch / ONNX of the medians; ``uptime`` load averages before and after.
Pairs: seeded, 50-100 m apart in the unseen part of the map, as in evaluation.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

import models.policy.network  # noqa: E402, F401  (torch before any GL context: importing it later segfaults here)
from models.evaluation.runs import sample_pairs  # noqa: E402
from server.messages import GoalPoint, PlanRequest, StartPose  # noqa: E402
from server.service import SHIPPED_CHECKPOINTS, PlanningService  # noqa: E402
from server.session import ServiceOptions  # noqa: E402
from terrains import default_terrain  # noqa: E402

BACKENDS = ("torch", "onnx")


def load_average() -> str:
    return " / ".join(f"{x:.1f}" for x in os.getloadavg())


def measure(services: dict[str, PlanningService], requests: list[PlanRequest]) -> dict[str, dict[str, list[float]]]:
    """Every request on every backend, alternating which goes first; per backend the three times."""
    times = {b: {"inference_ms": [], "render_ms": [], "latency_ms": []} for b in services}
    for i, request in enumerate(requests):
        for backend in BACKENDS if i % 2 == 0 else BACKENDS[::-1]:
            t0 = time.perf_counter()
            reply = services[backend].plan(request)
            times[backend]["latency_ms"].append(1e3 * (time.perf_counter() - t0))
            times[backend]["inference_ms"].append(float(reply.inference_ms))
            times[backend]["render_ms"].append(float(reply.render_ms))
    return times


def table(planner: str, times: dict[str, dict[str, list[float]]], plans: int) -> list[str]:
    def cell(values: list[float]) -> str:
        v = np.asarray(values)
        return f"{np.median(v):.2f} ({v.mean():.2f} ± {v.std():.2f})"

    rows = []
    for backend in BACKENDS:
        t = times[backend]
        rows.append(f"| {planner} | {backend} | {plans} | {cell(t['inference_ms'])} | {cell(t['render_ms'])} | "
                    f"{cell(t['latency_ms'])} |")
    ratio = {k: np.median(times["torch"][k]) / np.median(times["onnx"][k]) for k in ("inference_ms", "latency_ms")}
    rows.append(f"| {planner} | torch / onnx (medians) | | {ratio['inference_ms']:.2f}x | | {ratio['latency_ms']:.2f}x |")
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plans", type=int, default=60, help="plans per backend and planner")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    emap = default_terrain()
    policies = {name: SHIPPED_CHECKPOINTS / f"{name}.pt" for name in ("bc", "ours")}
    load_before = load_average()
    services = {b: PlanningService(emap, policies=policies,
                                   options=ServiceOptions(policy_workers=1, policy_backend=b)) for b in BACKENDS}
    try:
        for service in services.values():
            service.warm_up()
        sources = {b: {n: Path(p.source).name for n, p in s.policies.items()} for b, s in services.items()}
        pairs = sample_pairs(emap, args.plans, args.seed, expert=services["onnx"].expert_config)
        lines = ["| planner | backend | plans | inference ms: median (mean ± std) | render ms | "
                 "plan latency ms |", "| --- | --- | ---: | ---: | ---: | ---: |"]
        for planner in ("ours", "bc"):
            requests = [PlanRequest(planner, StartPose(*p.start), GoalPoint(*p.goal)) for p in pairs]
            measure(services, requests[:3])  # warm the code paths, not timed
            lines += table(planner, measure(services, requests), len(requests))
    finally:
        for service in services.values():
            service.close()
    print(f"Machine: {os.cpu_count()} CPUs; load average (1/5/15 min) {load_before} before, {load_average()} after; "
          f"files run: {sources}\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
