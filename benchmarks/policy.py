"""Benchmark: closed-loop Push-L success of the state-diffusion policy (ours) against
Diffusion Policy (dp) and the no-inverse-dynamics ablation (ours-no-inv), same seeds.

    python benchmarks/policy.py [--ours fixtures/policy/ours.pt] [--dp CKPT]
                                [--ours-no-inv CKPT] [--seeds 100000-100049] [--max-steps 500]

``--ours-no-inv`` defaults to the ours checkpoint with the pusher read-out (the same state
diffusion network; actions = its predicted pusher positions). Prints a Markdown table and
writes it into ``benchmarks/policy.md`` (``--md``) between the lines ``BEGIN_MARK`` and
``END_MARK`` below, keeping the prose around them (``--protocol NAME``: that protocol's own
pair of markers, :func:`markers`, so one file holds the paper protocol's table and the
shipped one's). Each measured row is merged into ``--results`` as soon as it is done, re-reading the file first, so two runs with different
``--rows`` can share one results file side by side. Runs with one torch thread.
"""

from __future__ import annotations

import argparse
import platform
import re
import shlex
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

if TYPE_CHECKING:
    from policy.diffusion.config import DiffusionConfig


def markers(protocol: str | None = None) -> tuple[str, str]:
    """The (begin, end) marker lines around a generated table; each ``--protocol`` has its own
    pair, so one Markdown file holds a table per protocol."""
    tag = f" ({protocol})" if protocol else ""
    return (f"<!-- benchmarks/policy.py: generated table{tag}, begin -->",
            f"<!-- benchmarks/policy.py: generated table{tag}, end -->")


BEGIN_MARK, END_MARK = markers()


def splice_generated(md_path: Path, block: str, protocol: str | None = None) -> str:
    """The text of ``md_path`` with the part between the ``protocol``'s markers (:func:`markers`)
    replaced by ``block`` (markers kept); a missing file gets the block alone.

    Raises ``ValueError`` naming the file when it exists without exactly one pair of markers in
    order, so hand-written prose is never overwritten."""
    begin, end = markers(protocol)
    wrapped = f"{begin}\n{block.rstrip()}\n{end}"
    if not md_path.is_file():
        return wrapped + "\n"
    text = md_path.read_text()
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(
            f"{md_path}: expected one line {begin!r} followed later by one line {end!r} "
            "around the generated table (add them where the table goes, or pass --md to a new file); "
            "nothing was written")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + wrapped + tail


def read_results(res_path: Path) -> dict:
    """The rows by key in ``res_path`` ({} when it does not exist); ``ValueError`` naming the file
    when it is not a JSON object."""
    import json

    if not res_path.is_file():
        return {}
    try:
        cache = json.loads(res_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{res_path}: not JSON ({e.msg} at line {e.lineno}); expected the rows by key "
                         "that this script writes (or pass --results to a new file)") from None
    if not isinstance(cache, dict):
        raise ValueError(f"{res_path}: expected a JSON object of rows by key, got {type(cache).__name__}")
    return cache


def merge_result(res_path: Path, key: str, row: dict) -> dict:
    """Re-read ``res_path`` (a JSON object of rows by key), set ``key`` to ``row`` and write it
    back atomically; returns the merged object. Rows other runs wrote meanwhile are kept."""
    import json

    from s2r.core.atomic import write_text_atomic

    cache = read_results(res_path)
    cache[key] = row
    write_text_atomic(res_path, json.dumps(cache, indent=2))
    return cache


def _sampler_label(d: DiffusionConfig) -> str:
    """How a row's policy samples: the sampler and its steps, and the candidates ranked per
    call with their temperature when more than one (``DiffusionConfig.num_candidates``)."""
    label = f"{d.sampler} x{d.num_inference_steps}"
    if d.num_candidates > 1:
        label += f", best of {d.num_candidates} at temperature {d.init_noise_temperature:g}"
    return label


def _row(name: str, ckpt: Path, readout: str | None, seeds: list[int], max_steps: int) -> dict:
    from policy.diffusion.checkpoint import load_checkpoint
    from policy.diffusion.evaluation import evaluate_with_latency
    from policy.diffusion.runtime import load_policy_from_checkpoint

    data = load_checkpoint(ckpt)
    pol = load_policy_from_checkpoint(ckpt, readout=readout)
    res = evaluate_with_latency(pol, seeds, max_steps=max_steps, progress=True)
    tc = data.get("train_config", {})
    return {
        "name": name,
        "checkpoint": str(ckpt),
        "readout": readout or pol.model.default_readout,
        "success_rate": res["success_rate"],
        "mean_score": res["mean_score"],
        "mean_steps_success": res["mean_steps_success"],
        "block_left_arena": res["episodes_block_left_arena"],
        "inference_ms_median": res["inference_ms_median"],
        "inference_ms_p95": res["inference_ms_p95"],
        "train_steps": int(data.get("step", 0)),
        "batch": tc.get("batch_size"),
        "train_min": float(data.get("train_seconds", 0.0)) / 60.0,
        "params_M": sum(v.numel() for v in data["ema"]["model"].values()) / 1e6,
        "episodes": res["episodes"],
        "eval_s": res["wall_s"],
        "sampler": _sampler_label(pol.cfg.diffusion),
    }


def main(argv: list[str] | None = None) -> int:
    import torch

    from policy.pushl.evaluate import parse_seed_range

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ours", default=str(ROOT / "fixtures/policy/ours.pt"))
    ap.add_argument("--dp", default=str(ROOT / "fixtures/policy/dp.pt"))
    ap.add_argument("--ours-no-inv", default=None, help="separately trained ours-no-inv checkpoint")
    ap.add_argument("--seeds", default="100000-100049")
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--md", default=str(ROOT / "benchmarks/policy.md"))
    ap.add_argument("--rows", default="ours,ours-no-inv,dp",
                    help="rows to measure now; the others are taken from --results (earlier runs, same seeds)")
    ap.add_argument("--results", default=str(ROOT / "benchmarks/policy.json"), help="per-row results (read / updated)")
    ap.add_argument("--protocol", default=None, metavar="NAME",
                    help="the table's protocol (e.g. paper, shipped): its own markers in --md and its heading; "
                         "give each protocol its own --results")
    args = ap.parse_args(argv)
    if args.protocol is not None and not re.fullmatch(r"[a-z0-9][a-z0-9-]{0,31}", args.protocol):
        print(f"error: --protocol {args.protocol!r}: expected a short lower-case name such as 'paper' or 'shipped' "
              "(letters, digits, '-')", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    seeds = parse_seed_range(args.seeds)

    jobs = [("ours", "ours", Path(args.ours), None)]
    if args.ours_no_inv:
        jobs.append(("ours-no-inv", "ours-no-inv", Path(args.ours_no_inv), None))
    else:
        jobs.append(("ours-no-inv", "ours-no-inv (ours net, pusher read-out)", Path(args.ours), "pusher"))
    jobs.append(("dp", "dp (baseline)", Path(args.dp), None))
    wanted = {r.strip() for r in args.rows.split(",") if r.strip()}
    res_path = Path(args.results)
    try:  # the outputs are checked before the work: markers present (or a new file), results readable
        splice_generated(Path(args.md), "", args.protocol)
        read_results(res_path)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    key_seeds = f"{seeds[0]}-{seeds[-1]}x{len(seeds)}@{args.max_steps}"
    t0 = time.time()
    for key, name, ck, ro in jobs:
        if key not in wanted:
            continue
        if not ck.is_file():
            print(f"skip {name}: {ck} not found", file=sys.stderr)
            continue
        r = _row(name, ck, ro, seeds, args.max_steps)
        r["seeds"] = key_seeds
        merge_result(res_path, key, r)
        print(f"{name}: success {r['success_rate']:.3f} score {r['mean_score']:.3f} "
              f"latency {r['inference_ms_median']:.1f} ms", file=sys.stderr)
    # every row from the results file, read at the end: this run's rows were merged into it, and a
    # run beside this one that finished first counts too
    cache = read_results(res_path)
    rows = [cache[key] for key, *_ in jobs if cache.get(key, {}).get("seeds") == key_seeds]
    order = {"ours": 0, "ours-no-inv": 1, "dp": 2}
    rows.sort(key=lambda r: min((v for k, v in order.items() if r["name"].startswith(k)), default=9))
    lines = [
        f"## Protocol: {args.protocol}" if args.protocol else "# Push-L policy benchmark",
        "",
        f"Seeds {seeds[0]}..{seeds[-1]} ({len(seeds)} episodes), at most {args.max_steps} steps, stop on success "
        "(the seed's protocol, `policy.pushl.evaluate`). Paper (Chen et al., ICRA 2025, Push-L): ours 0.793, DP 0.474.",
        "Inference: ms per planning call (one call every T_a = 4 control steps), batch 1, 1 torch thread, "
        f"traced U-Net; CPU `{platform.processor() or platform.machine()}`, shared with other jobs.",
        "Block left arena: episodes in which the pusher squeezed a block through a wall (the kinematic pusher "
        "is not stopped by the walls; such a block is out of play for the rest of the episode).",
        "",
        "| policy | success | mean score | steps (successes) | block left arena | inference ms median / p95 | train steps x batch | train min | params (M) | sampler | demos |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    from policy.diffusion.checkpoint import load_checkpoint

    for r in rows:
        ds = load_checkpoint(r["checkpoint"]).get("dataset", {}) if Path(r["checkpoint"]).is_file() else {}
        r["demos"] = f"{ds.get('episodes', '?')} ({ds.get('samples', '?')} steps)"
        st = f"{r['mean_steps_success']:.0f}" if r["mean_steps_success"] else "-"
        lines.append(
            f"| {r['name']} | {r['success_rate']:.3f} | {r['mean_score']:.3f} | {st} | {r.get('block_left_arena', '-')} | "
            f"{r['inference_ms_median']:.1f} / {r['inference_ms_p95']:.1f} | {r['train_steps']} x {r['batch']} | "
            f"{r['train_min']:.0f} | {r['params_M']:.2f} | {r['sampler']} | {r['demos']} |"
        )
    def _rel(p: str) -> str:
        q = Path(p)
        return str(q.relative_to(ROOT)) if q.is_relative_to(ROOT) else p

    lines += ["", "Checkpoints: " + ", ".join(f"{r['name']}: `{_rel(r['checkpoint'])}`" for r in rows),
              f"Command: `python benchmarks/policy.py {shlex.join(argv if argv is not None else sys.argv[1:])}` "
              f"(this run {(time.time() - t0) / 60:.1f} min; rows not measured now come from `{_rel(str(res_path))}`).", ""]
    text = "\n".join(lines)
    print(text)
    from s2r.core.atomic import write_text_atomic

    write_text_atomic(args.md, splice_generated(Path(args.md), text, args.protocol))
    return 0


if __name__ == "__main__":
    sys.exit(main())
