"""Checkpoint selection by closed-loop rollouts: evaluate a run's EMA snapshots on
validation seeds and keep the best (the authors keep checkpoints by rollouts too).

Candidates are the ``ema_<step>.pt`` snapshots of a run folder and the EMA of its
``last.pt`` (skipped when a snapshot of the same step exists: the same weights). Each is
rolled out with :func:`policy.diffusion.evaluation.evaluate_with_latency` (the project's
Push-L evaluator) on the same seeds; the best has the highest success rate, then the
highest mean score, then the later step (a deterministic tie-break: the longer-trained
weights). The test seeds (:data:`policy.pushl.evaluate.TEST_SEEDS`) are refused: choosing
on them would leak the test set into the result.

Several runs (training seeds of one configuration) can be screened together, optionally
only at some steps (:func:`list_snapshots` ``steps``). The best of many noisy candidates is
biased upward on the seeds it won on, so :func:`confirm_best` judges it again on fresh
validation seeds against an incumbent (the shipped checkpoint): the challenger must win
there (more successes, then a higher mean score; a tie keeps the incumbent).
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from s2r.core.errors import S2RError

SNAPSHOT_RE = re.compile(r"^ema_(\d+)\.pt$")


@dataclass(frozen=True)
class Snapshot:
    """One candidate: its training step and file (``last.pt`` or ``ema_<step>.pt``)."""

    step: int
    path: Path


def check_validation_seeds(seeds: Sequence[int]) -> list[int]:
    """``seeds`` as a list, or :class:`S2RError` if any is a test seed (100000-100049):
    choosing a checkpoint on them would leak the test set into the choice."""
    from policy.pushl.evaluate import refuse_test_seeds

    return refuse_test_seeds(seeds, "choosing a checkpoint", "validation seeds (e.g. 5000-5019)")


def list_snapshots(run_dir: str | Path, steps: Sequence[int] | None = None) -> list[Snapshot]:
    """The run's candidates by step: every ``ema_<step>.pt`` and ``last.pt`` (its step read
    from the file, dropped when a snapshot has the same step); with ``steps``, only those
    training steps.

    Raises:
        S2RError: not a folder, no candidate in it, or a wanted step missing.
    """
    from policy.diffusion.checkpoint import load_checkpoint

    run = Path(run_dir)
    if not run.is_dir():
        raise S2RError(f"--run {run}: not a folder (expected a `s2r policy train --out` folder)")
    snaps = {int(m.group(1)): run / f.name for f in run.iterdir() if (m := SNAPSHOT_RE.match(f.name)) and f.is_file()}
    last = run / "last.pt"
    if last.is_file():
        step = int(load_checkpoint(last).get("step", -1))
        snaps.setdefault(step, last)
    if not snaps:
        raise S2RError(f"--run {run}: no ema_<step>.pt or last.pt in it (nothing to select from)")
    if steps is not None:
        missing = sorted(set(steps) - set(snaps))
        if missing:
            raise S2RError(f"--run {run}: no snapshot at step(s) {', '.join(map(str, missing))} "
                           f"(it has {', '.join(map(str, sorted(snaps)))})")
        snaps = {k: v for k, v in snaps.items() if k in set(steps)}
    return [Snapshot(step, path) for step, path in sorted(snaps.items())]


def evaluate_snapshot(snap: Snapshot, seeds: Sequence[int], max_steps: int, sampling: dict[str, Any],
                      progress: bool = False,
                      on_episode: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Roll out one candidate's EMA weights on ``seeds`` (episodes of at most ``max_steps``
    control steps); a row ``{step, path, train_seed, successes, success_rate, mean_score, episodes,
    mean_steps}`` (``train_seed``: the run's ``--seed`` from its checkpoint, None if unrecorded).

    ``sampling``: keyword overrides of :func:`policy.diffusion.runtime.load_policy_from_checkpoint`
    (``diffusion``: a dict for :func:`policy.diffusion.config.with_sampling`). ``on_episode``:
    called with each episode's summary as it ends."""
    from policy.diffusion.checkpoint import load_checkpoint
    from policy.diffusion.evaluation import evaluate_with_latency
    from policy.diffusion.runtime import load_policy_from_checkpoint

    seed = (load_checkpoint(snap.path).get("train_config") or {}).get("seed")
    pol = load_policy_from_checkpoint(snap.path, **sampling)
    res = evaluate_with_latency(pol, list(seeds), max_steps=max_steps, progress=progress, on_episode=on_episode)
    return {
        "step": snap.step,
        "path": str(snap.path),
        "train_seed": None if seed is None else int(seed),
        "successes": int(round(float(res["success_rate"]) * int(res["episodes"]))),
        "success_rate": float(res["success_rate"]),
        "mean_score": float(res["mean_score"]),
        "episodes": int(res["episodes"]),
        "mean_steps": float(res["mean_steps"]),
    }


def best_row(rows: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """The row with the highest success rate, then mean score, then step (later wins ties)."""
    rows = list(rows)
    if not rows:
        raise ValueError("best_row: no rows")
    return max(rows, key=lambda r: (r["success_rate"], r["mean_score"], r["step"]))


def _pool_job(job: tuple[Snapshot, list[int], int, dict[str, Any], Any]) -> dict[str, Any]:
    snap, seeds, max_steps, sampling, episodes = job
    report = None if episodes is None else (lambda ep: episodes.put(bool(ep["success"])))
    return evaluate_snapshot(snap, seeds, max_steps, sampling, on_episode=report)


class _EpisodeBar:
    """A tqdm bar over every candidate's episodes, fed from a queue of successes (bools)."""

    def __init__(self, total: int) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="episodes", unit="ep", file=sys.stderr, dynamic_ncols=True, position=1)
        self.successes = 0

    def drain(self, episodes: Any, timeout_s: float) -> None:
        """Count what is queued, waiting up to ``timeout_s`` s for the first item."""
        import queue

        try:
            item = episodes.get(timeout=timeout_s) if timeout_s > 0 else episodes.get_nowait()
            while True:
                self.successes += bool(item)
                self.bar.update(1)
                self.bar.set_postfix(successes=self.successes)
                item = episodes.get_nowait()
        except queue.Empty:
            pass

    def close(self) -> None:
        self.bar.close()


def evaluate_snapshots(
    snaps: Sequence[Snapshot],
    seeds: Sequence[int],
    max_steps: int = 500,
    sampling: dict[str, Any] | None = None,
    workers: int = 1,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """:func:`evaluate_snapshot` for every candidate, in ``workers`` spawned processes (one
    candidate per task; each process single-threaded), rows sorted by step. A progress bar
    counts candidates; a second counts the episodes of all candidates (with one worker, each
    rollout's own episode bar; with several, the workers report each episode as it ends)."""
    if workers < 1:
        raise S2RError(f"--workers must be >= 1, got {workers}")
    sampling = dict(sampling or {})
    seeds = list(seeds)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(snaps), desc="select", unit="ckpt", file=sys.stderr, dynamic_ncols=True)
    rows: list[dict[str, Any]] = []

    def done(row: dict[str, Any]) -> None:
        rows.append(row)
        if on_row is not None:
            on_row(row)
        if bar is not None:
            best = best_row(rows)
            bar.update(1)
            bar.set_postfix(best=f"step {best['step']} {best['success_rate']:.2f}/{best['mean_score']:.3f}")

    try:
        if workers == 1 or len(snaps) == 1:
            for s in snaps:
                done(evaluate_snapshot(s, seeds, max_steps, sampling, progress=progress))
        else:
            import multiprocessing as mp

            # spawn, not fork: a worker forked after torch has run in this process waits forever on a
            # lock inherited from it (seen with the shipped-size checkpoints: futex wait, 0% CPU)
            ctx = mp.get_context("spawn")
            with ctx.Manager() as manager, ctx.Pool(min(workers, len(snaps))) as pool:
                episodes = manager.Queue() if progress else None
                pending = [pool.apply_async(_pool_job, ((s, seeds, max_steps, sampling, episodes),)) for s in snaps]
                ep_bar = _EpisodeBar(len(snaps) * len(seeds)) if progress else None
                while pending:
                    if ep_bar is not None:
                        ep_bar.drain(episodes, timeout_s=0.5)
                    else:
                        pending[0].wait(0.5)
                    for t in [t for t in pending if t.ready()]:
                        pending.remove(t)
                        done(t.get())  # re-raises a worker's error here
                if ep_bar is not None:
                    ep_bar.drain(episodes, timeout_s=0.0)
                    ep_bar.close()
    finally:
        if bar is not None:
            bar.close()
    return sorted(rows, key=lambda r: (r["step"], r["path"]))


def check_fresh_seeds(screen: Sequence[int], confirm: Sequence[int]) -> list[int]:
    """``confirm`` as a list of validation seeds none of which is in ``screen``, or
    :class:`S2RError`: a confirmation on seeds the screen already used is not fresh."""
    confirm = check_validation_seeds(confirm)
    shared = sorted(set(screen) & set(confirm))
    if shared:
        raise S2RError(f"--confirm-seeds share {len(shared)} seed(s) with --seeds (first {shared[0]}); "
                       "expected validation seeds the screen did not use (e.g. the next 100)")
    return confirm


def confirm_best(best: dict[str, Any], incumbent: str | Path | None, seeds: Sequence[int], max_steps: int = 500,
                 sampling: dict[str, Any] | None = None, workers: int = 1, progress: bool = True
                 ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Judge the screen's ``best`` row again on fresh ``seeds``, beside ``incumbent`` (a
    checkpoint, sampled with the same ``sampling``; None: the challenger alone, which then
    wins). Returns (the winning confirmation row, both rows); the challenger wins only with
    more successes, or as many and a higher mean score: a tie keeps the incumbent."""
    snaps = [Snapshot(int(best["step"]), Path(best["path"]))]
    if incumbent is not None:
        from policy.diffusion.checkpoint import load_checkpoint

        if Path(best["path"]).resolve() == Path(incumbent).resolve():
            raise S2RError(f"--against {incumbent} is the screen's best itself; nothing to confirm it against")
        snaps.append(Snapshot(int(load_checkpoint(incumbent).get("step", -1)), Path(incumbent)))
    rows = {r["path"]: r for r in
            evaluate_snapshots(snaps, seeds, max_steps, sampling, workers=min(workers, len(snaps)), progress=progress)}
    challenger = dict(rows[str(snaps[0].path)], role="challenger")
    if incumbent is None:
        return challenger, [challenger]
    champ = dict(rows[str(snaps[1].path)], role="incumbent")
    won = (challenger["success_rate"], challenger["mean_score"]) > (champ["success_rate"], champ["mean_score"])
    return (challenger if won else champ), [challenger, champ]


def export_selected(row: dict[str, Any], out: str | Path, seeds: Sequence[int], max_steps: int,
                    diffusion: dict[str, Any] | None = None, rows: Sequence[dict[str, Any]] = ()) -> Path:
    """Export the chosen candidate to ``out`` (atomically, as ``s2r policy export``) with a
    ``selection`` record (seeds, step limit, the table); sampling overrides used for the
    choice (``diffusion``, :func:`policy.diffusion.config.with_sampling` keywords) are
    written into its policy config, so the exported file samples as it was judged."""
    from policy.diffusion.checkpoint import export_checkpoint

    extra: dict[str, Any] = {
        "selection": {"seeds": [int(s) for s in seeds], "max_steps": int(max_steps), "step": int(row["step"]),
                      "sampling": dict(diffusion or {}), "rows": [dict(r) for r in rows]},
    }
    return export_checkpoint(row["path"], out, extra=extra, diffusion=diffusion)
