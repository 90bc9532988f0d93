"""Perturbation robustness: the paper's four human perturbations (separate, along, squeeze,
far; :mod:`s2r.loop.perturbation`) x a few seeds, for the scripted expert and the shipped
policy, success with and without the perturbation side by side.

Two modes (both by default):

- ``plain``: the plain simulation (:class:`policy.pushl.env.PushLEnv`, no cameras; the
  perturbation moves its pymunk bodies; :func:`s2r.loop.perturbation.run_plain_episode`):
  cheap, for the big table (both policies, every kind, each trigger);
- ``cameras``: the synthetic twin through rendering, perception, IK and the twin arm
  (:class:`s2r.loop.session.SyntheticSession`, ``--physics pushl`` by default, shadows off),
  the same loop as ``s2r run --perturb``: a small table that adds perception's
  re-acquisition frames.

Each perturbation uses its kind's defaults (separate 80 mm, along 60 mm, squeeze 40 mm,
far: the farthest free spot; the block nearest the pusher) and a trigger: ``r0.5`` (after
the first step whose true score reaches 0.5: the perturbation undoes progress) or ``50``
(after control step 50). "recovered" and "steps to recover" follow the module's definition
(the first step back at the score before the perturbation, or success).

    python benchmarks/perturbation.py --seeds 100000-100019 --camera-seeds 100000,100002 \\
        --save benchmarks/results/perturbation.json --md benchmarks/perturbation.md
    python benchmarks/perturbation.py --from-json benchmarks/results/perturbation.json --md benchmarks/perturbation.md
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from s2r.loop.perturbation import KINDS, parse_perturbation  # noqa: E402

#: Row name -> policy spec. The tables in perturbation.md were measured when "expert" was the
#: planner with memory (now "expert-legacy"); "expert" is now the state-consistent expert.
POLICIES = {"expert": "expert", "expert-legacy": "expert-legacy", "ours": str(ROOT / "fixtures" / "policy" / "ours.pt")}


def _seeds(text: str) -> list[int]:
    from policy.pushl.evaluate import parse_seed_range

    return parse_seed_range(text)


def _checkpoint(rows: list[dict], save: str | None) -> None:
    """Write the rows so far (a long run that is stopped keeps what it measured)."""
    if save:
        from s2r.core.atomic import write_text_atomic

        write_text_atomic(save, json.dumps(rows, separators=(",", ":")))


def run_plain(policies: list[str], seeds: list[int], triggers: list[str], max_steps: int,
              rows: list[dict] | None = None, save: str | None = None) -> list[dict]:
    from policy.pushl.policy import load_policy
    from s2r.loop.perturbation import run_plain_episode

    rows = [] if rows is None else rows
    for name in policies:
        pol = load_policy(POLICIES[name])
        for seed in seeds:
            for spec in [None] + [f"{k}@{t}" for t in triggers for k in KINDS]:
                t0 = time.perf_counter()
                specs = [] if spec is None else [parse_perturbation(spec)]
                out = run_plain_episode(pol, specs, seed=seed, max_steps=max_steps)
                rows.append({"mode": "plain", "policy": name, "seed": seed, "spec": spec,
                             "wall_s": time.perf_counter() - t0} | out)
            print(f"[perturbation] plain {name} seed {seed} done", file=sys.stderr, flush=True)
            _checkpoint(rows, save)
    return rows


def run_cameras(seeds: list[int], triggers: list[str], max_steps: int, physics: str,
                rows: list[dict] | None = None, save: str | None = None) -> list[dict]:
    from policy.pushl.task import reset_state
    from s2r.loop.session import SessionConfig, SyntheticSession

    session = SyntheticSession(SessionConfig(policy="expert", physics=physics, max_steps=max_steps, shadows=False))
    rows = [] if rows is None else rows
    try:
        for seed in seeds:
            for spec in [None] + [f"{k}@{t}" for t in triggers for k in KINDS]:
                t0 = time.perf_counter()
                session.config.perturbations = () if spec is None else (parse_perturbation(spec),)
                out = session.run_episode(reset_state(seed))
                s = out.summary()
                rows.append({"mode": "cameras", "physics": physics, "policy": "expert", "seed": seed, "spec": spec,
                             "wall_s": time.perf_counter() - t0, "success": s["success"], "steps": s["steps"],
                             "max_reward": s["max_reward"], "final_reward": s["final_reward"],
                             "perception_error": s["perception_error"], "perturbations": s.get("perturbations", [])})
                print(f"[perturbation] cameras seed {seed} {spec}: success {s['success']} in {s['steps']} steps "
                      f"({rows[-1]['wall_s']:.0f} s)", file=sys.stderr, flush=True)
                _checkpoint(rows, save)
    finally:
        session.close()
    return rows


def _median(xs: list[float]) -> str:
    return "-" if not xs else f"{float(np.median(xs)):.0f}"


def table(rows: list[dict], mode: str) -> str:
    rows = [r for r in rows if r["mode"] == mode]
    if not rows:
        return ""
    cams = mode == "cameras"
    head = ["policy", "perturbation", "success without", "success with", "applied", "recovered / applied",
            "steps to recover (median)", "score drop (mean)"]
    if cams:
        head.append("re-acquisition frames (max)")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for pol in dict.fromkeys(r["policy"] for r in rows):
        base = {r["seed"]: r for r in rows if r["policy"] == pol and r["spec"] is None}
        for spec in dict.fromkeys(r["spec"] for r in rows if r["policy"] == pol and r["spec"] is not None):
            sel = [r for r in rows if r["policy"] == pol and r["spec"] == spec]
            evs = [r["perturbations"][0] for r in sel]
            app = [e for e in evs if e["applied"]]
            rec = [e for e in app if e["recovered"]]
            n = len(sel)
            wo = sum(base[r["seed"]]["success"] for r in sel if r["seed"] in base)
            drop = [e["score_before"] - e["score_after"] for e in app]
            cells = [pol, f"`{spec}`", f"{wo}/{n}", f"{sum(r['success'] for r in sel)}/{n}", f"{len(app)}/{n}",
                     f"{len(rec)}/{len(app)}", _median([e["recovery_steps"] for e in rec]),
                     "-" if not drop else f"{np.mean(drop):.2f}"]
            if cams:
                fr = [v for e in app for v in e["reacquire_frames"].values()]
                cells.append("-" if not fr else ("never" if None in fr else str(max(fr))))
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=["plain", "cameras", "both"], default="both")
    ap.add_argument("--seeds", default="100000-100019", help="plain mode: Push-L reset seeds (e.g. 100000-100019)")
    ap.add_argument("--camera-seeds", default="100000", help="cameras mode: seeds (each costs ~5 episodes)")
    ap.add_argument("--policies", default="expert,ours", help="plain mode: expert and/or ours (fixtures/policy/ours.pt)")
    ap.add_argument("--triggers", default="r0.5,50", help="plain mode: comma list of triggers (rR or STEP)")
    ap.add_argument("--camera-triggers", default="r0.5", help="cameras mode: triggers")
    ap.add_argument("--physics", choices=["pushl", "mujoco"], default="pushl", help="cameras mode: block physics")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--save", default=None, help="write all rows (JSON)")
    ap.add_argument("--from-json", default=None, help="tabulate saved rows instead of running")
    ap.add_argument("--md", default=None, help="write the tables (markdown) to this file")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    if a.from_json:
        rows = json.loads(Path(a.from_json).read_text())
    else:
        os.environ.setdefault("MUJOCO_GL", "egl")
        rows: list[dict] = []
        if a.mode in ("plain", "both"):
            run_plain([p.strip() for p in a.policies.split(",") if p.strip()], _seeds(a.seeds),
                      [t.strip() for t in a.triggers.split(",") if t.strip()], a.max_steps, rows, a.save)
        if a.mode in ("cameras", "both"):
            run_cameras(_seeds(a.camera_seeds), [t.strip() for t in a.camera_triggers.split(",") if t.strip()],
                        a.max_steps, a.physics, rows, a.save)
        _checkpoint(rows, a.save)
    text = []
    for mode in ("plain", "cameras"):
        t = table(rows, mode)
        if t:
            text.append(f"### {mode}\n\n{t}\n")
    print("\n".join(text))
    print(f"[perturbation] {len(rows)} episodes, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if a.md:
        from s2r.core.atomic import write_text_atomic

        write_text_atomic(a.md, "\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
