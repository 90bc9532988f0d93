"""Closed-loop evaluation on the 12 fixed configurations (fixtures/eval/closed_loop_12.json):
the scripted expert (baseline) and the shipped policy, through rendering, perception, IK
and the twin arm, in the same run. Prints a table; ``--md FILE`` also writes it.

    python benchmarks/closed_loop.py                       # both, ~1 s per control step here
    python benchmarks/closed_loop.py --from-json benchmarks/results/closed_loop_expert.json \
        benchmarks/results/closed_loop_ours.json           # format saved `s2r run --json` outputs

Each result is the output of ``s2r run --init-states fixtures/eval/closed_loop_12.json --json``.
``--workers N`` splits the 12 configurations over N ``s2r run`` processes (one core each)
and merges their outputs: counts and means are exact; ``loop_latency_ms_median`` of a
merged run is the median of the per-episode loop medians.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "fixtures" / "eval" / "closed_loop_12.json"


def _cmd(policy: str, configs: Path, extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "s2r.cli", "run", "--policy", policy, "--init-states", str(configs), "--json", *extra]


def merge(parts: list[dict]) -> dict:
    """One result from the outputs of runs over disjoint chunks of the configurations."""
    eps = [e for p in parts for e in p["per_episode"]]
    n = max(1, len(eps))
    out = {k: v for k, v in parts[0].items() if k not in ("per_episode",)}
    out.update(
        episodes=len(eps),
        successes=sum(bool(e["success"]) for e in eps),
        success_rate=sum(bool(e["success"]) for e in eps) / n,
        mean_score=float(np.mean([e["max_reward"] for e in eps])),
        mean_steps=float(np.mean([e["steps"] for e in eps])),
        loop_latency_ms_median=float(np.median([e["latency"]["loop"]["median_ms"] for e in eps])),
        wall_s=max(p.get("wall_s", 0.0) for p in parts),
        workers=len(parts),
        per_episode=eps,
    )
    return out


def run(policy: str, extra: list[str], workers: int = 1) -> dict:
    """``s2r run`` over the 12 configurations, in ``workers`` parallel processes."""
    if workers <= 1:
        out = subprocess.run(_cmd(policy, CONFIGS, extra), check=True, capture_output=True, text=True, cwd=ROOT)
        return json.loads(out.stdout)
    configs = json.loads(CONFIGS.read_text())
    chunks = [configs[i::workers] for i in range(workers)]
    order = [c["name"] for c in configs]
    with tempfile.TemporaryDirectory() as tmp:
        procs = []
        for i, chunk in enumerate(chunks):
            f = Path(tmp) / f"configs_{i}.json"
            f.write_text(json.dumps(chunk))
            procs.append(subprocess.Popen(_cmd(policy, f, extra), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT))
        parts = []
        for p in procs:
            stdout, _ = p.communicate()
            if p.returncode != 0:
                raise SystemExit(f"s2r run failed (exit {p.returncode}) for {policy}")
            parts.append(json.loads(stdout))
    res = merge(parts)
    res["per_episode"].sort(key=lambda e: order.index(e["name"]))
    return res


def table(results: list[dict]) -> str:
    names = [e["name"] for e in results[0]["per_episode"]]
    head = "| configuration | " + " | ".join(r["policy"].split("/")[-1] for r in results) + " |"
    lines = [head, "|---" * (len(results) + 1) + "|"]
    for i, n in enumerate(names):
        cells = []
        for r in results:
            e = r["per_episode"][i]
            cells.append(f"{'solved' if e['success'] else 'no'} ({e['steps']} steps, score {e['max_reward']:.2f})")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines.append("| **solved** | " + " | ".join(f"**{r['successes']}/{r['episodes']}**" for r in results) + " |")
    lines.append("| loop latency median (ms) | " + " | ".join(f"{r['loop_latency_ms_median']:.1f}" for r in results) + " |")
    pe = []
    for r in results:
        m = [e["perception_error"].get("trans_err_mm_median") for e in r["per_episode"] if e["perception_error"]]
        pe.append(f"{max(m):.2f}" if m else "-")
    lines.append("| worst per-episode perception error median (mm) | " + " | ".join(pe) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--from-json", nargs="+", default=None, help="saved `s2r run --json` results to tabulate")
    ap.add_argument("--policy", default=str(ROOT / "fixtures" / "policy" / "ours.pt"))
    ap.add_argument("--md", default=None)
    ap.add_argument("--workers", type=int, default=1, help="parallel `s2r run` processes per policy")
    ap.add_argument("--only", choices=["expert", "policy"], default=None, help="run one of the two")
    ap.add_argument("--save", default=None, help="folder: write closed_loop_<expert|ours>.json there")
    ap.add_argument("extra", nargs="*", help="extra `s2r run` options after --, e.g. -- --no-shadows")
    a = ap.parse_args()
    if a.workers < 1:
        ap.error(f"--workers {a.workers}: expected a count >= 1")
    if a.from_json:
        results = [json.loads(Path(p).read_text()) for p in a.from_json]
    else:
        results = []
        for name, pol in (("expert", "expert"), ("policy", a.policy)):
            if a.only in (None, name):
                t0 = time.perf_counter()
                r = run(pol, a.extra, a.workers)
                print(f"{pol}: {r['successes']}/{r['episodes']} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
                results.append(r)
                if a.save:
                    tag = "expert" if name == "expert" else "ours"
                    Path(a.save).mkdir(parents=True, exist_ok=True)
                    (Path(a.save) / f"closed_loop_{tag}.json").write_text(json.dumps(r, indent=1))
    text = table(results)
    print(text)
    if a.md:
        Path(a.md).write_text(text + "\n")


if __name__ == "__main__":
    main()
