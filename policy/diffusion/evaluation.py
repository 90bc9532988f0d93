"""Closed-loop evaluation of a diffusion policy with the project's Push-L evaluator
(``policy.pushl.evaluate``: seeds 100000..100049 by default, at most 500 steps, stop on
success), plus the per-call inference latency the policy records."""

from __future__ import annotations

import time
from typing import Any, Callable, Iterable

import numpy as np


def evaluate_with_latency(
    policy: Any, seeds: Iterable[int] | None = None, max_steps: int = 500, progress: bool = False,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """``policy.pushl.evaluate.evaluate_policy`` results plus ``inference_ms_median`` /
    ``inference_ms_p95`` (ms per planning call, from ``policy.latencies_ms``), ``act_calls``
    and ``wall_s``. ``on_episode``: passed on (called with each episode's summary as it ends)."""
    from policy.pushl.evaluate import evaluate_policy

    lat0 = len(getattr(policy, "latencies_ms", []))
    t0 = time.perf_counter()
    res = evaluate_policy(policy, seeds=seeds, max_steps=max_steps, progress=progress, on_episode=on_episode)
    lat = np.asarray(getattr(policy, "latencies_ms", [])[lat0:], dtype=float)
    res["inference_ms_median"] = float(np.median(lat)) if lat.size else None
    res["inference_ms_p95"] = float(np.percentile(lat, 95)) if lat.size else None
    res["plan_calls"] = int(lat.size)
    res["wall_s"] = time.perf_counter() - t0
    return res
