"""Diagnosis: where a state-diffusion plan loses its precision, one denoising step at a time.

    python benchmarks/policy_denoise.py --checkpoint C [--demos runs/demos_ps/ps_200.hdf5]
        [--limit 85] [--fraction 0.9] [--t 2,10,25,50,75,99] [--readout-noise 1,2,4] [--json]

At the takeover step k = round(f T) of each demonstration (``policy_handover.py``'s point)
the true window of T_p states (the demonstration's, from step k - T_s + 1) is noised to
diffusion step t with known noise (the observed steps kept clean, as in training), and the
network predicts x_0 in one step. Reported per t, each a median over the windows (sim units):

* the input noise on the next 4 pusher positions (what the network was given);
* the error of its predicted next 4 pusher positions;
* the error of the 4 actions the inverse model reads from the predicted states
  (``ours``), and, as the floor, of the actions it reads from the true future states.

At t = T - 1 (pure noise) x_0-hat is the network's conditional mean E[x_0 | observation],
the quantity a plain regression (``mlp_baseline.py``) learns; the last step of an 8-step
DDIM plan reads its x_0 from about t = 12. A state error that the inverse model turns into a
larger action error shows that the read-out amplifies it. ``ours`` checkpoints only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.append(str(ROOT / "benchmarks"))

#: next pusher positions / actions compared
N = 4


def denoise_errors(pol: Any, demos: list[dict[str, Any]], fraction: float, ts: list[int],
                   seed: int = 0, readout_noise: tuple[float, ...] = ()) -> dict[str, Any]:
    """The per-t medians described in the module doc for policy ``pol`` (a loaded ``ours``
    :class:`policy.diffusion.runtime.DiffusionPolicy`) at the takeover windows of ``demos``;
    ``readout_noise``: sigmas (sim units) of Gaussian noise put on the true future pusher
    positions (every predicted step, each axis) before the inverse read-out."""
    import torch

    from policy_handover import observations, takeover_window

    m, cfg = pol.model, pol.model.cfg
    D, first, pi = m.diffusion, cfg.T_s - 1, cfg.pusher_index
    windows, acts = [], []
    for d in demos:
        w, k = takeover_window(observations(d), fraction, cfg.T_s, cfg.T_a, cfg.T_p)
        windows.append(w)
        acts.append(np.asarray(d["actions"])[k : k + N])
    s0 = pol.state_norm.normalize(torch.as_tensor(np.array(windows), dtype=torch.float32))
    x0 = m.to_diffused(s0)  # what the U-Net diffuses (relative to the current state where so trained)
    A = np.array(acts)
    obs = s0[:, : cfg.T_s]
    cond, known = m._cond(obs), m._known_mask(len(x0))
    gen = torch.Generator().manual_seed(seed)

    def read_out(x: torch.Tensor) -> np.ndarray:
        win = m.inverse.windows(m.from_diffused(x, obs))
        j0 = first - (cfg.inverse.T_h - 1)
        return pol.action_norm.unnormalize(m.inverse(win[:, j0 : j0 + N])).numpy()

    def pusher(x: torch.Tensor) -> np.ndarray:
        return pol.state_norm.unnormalize(m.from_diffused(x, obs)).numpy()[:, first + 1 : first + 1 + N, pi : pi + 2]

    def med(err: np.ndarray) -> list[float]:
        return [float(v) for v in np.median(err, axis=0)]

    true_p = pusher(x0)
    S_true = pol.state_norm.unnormalize(s0)
    sens, gen_ro = [], torch.Generator().manual_seed(seed + 1)  # its own stream: the rows below stay as without it
    for sigma in readout_noise:  # the read-out alone: true future states, the pusher entries noised
        S = S_true.clone()
        S[:, first + 1 :, pi : pi + 2] += sigma * torch.randn(S[:, first + 1 :, pi : pi + 2].shape, generator=gen_ro)
        with torch.no_grad():
            a = read_out(m.to_diffused(pol.state_norm.normalize(S)))
        sens.append({"sigma": sigma, "action_error": med(np.linalg.norm(a - A, axis=2))})
    rows = []
    with torch.no_grad():
        floor = med(np.linalg.norm(read_out(x0) - A, axis=2))
        for t in ts:
            tt = torch.full((len(x0),), t, dtype=torch.long)
            x_t = torch.where(known, x0, D.q_sample(x0, tt, torch.randn(x0.shape, generator=gen)))
            eps, _ = D.split(m.unet(x_t, tt, cond), x0.shape[-1])
            x0_hat = torch.where(known, x0, D.predict_x0(D.schedule, eps, x_t, tt).clamp(-1.0, 1.0))
            rows.append({"t": t,
                         "input_noise_pusher": med(np.linalg.norm(pusher(x_t) - true_p, axis=2)),
                         "pusher_error": med(np.linalg.norm(pusher(x0_hat) - true_p, axis=2)),
                         "action_error": med(np.linalg.norm(read_out(x0_hat) - A, axis=2))})
    return {"windows": len(x0), "fraction": fraction, "inverse_on_true_states": floor, "by_t": rows,
            "readout_noise": sens}


def main(argv: list[str] | None = None) -> int:
    from s2r import argtypes as at
    from s2r.core.errors import S2RError

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="an `ours` checkpoint (.pt)")
    ap.add_argument("--demos", type=Path, default=ROOT / "fixtures/demos/pushl_expert_plan_starts_100.hdf5",
                    help="demonstrations (the training file measures the fit)")
    ap.add_argument("--limit", type=at.int_in(1, 100000, "a number of demonstrations"), default=85)
    ap.add_argument("--fraction", type=at.float_in(0.0, 1.0, hi_open=True), default=0.9,
                    help="takeover point, fraction of each demonstration (default 0.9)")
    ap.add_argument("--t", type=at.int_list(0, None, "diffusion steps"), default=[2, 10, 25, 50, 75, 99],
                    help="diffusion steps, comma list (default 2,10,25,50,75,99)")
    ap.add_argument("--readout-noise", type=at.float_list(None, "noise sigmas (sim units)"), default=[],
                    help="also read the actions out of the true future states with the pusher positions "
                         "noised by these sigmas (sim units, comma list): the inverse model's amplification")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    try:
        if any(v < 0 for v in args.readout_noise):
            raise S2RError(f"--readout-noise {min(args.readout_noise):g}: sigmas must be >= 0")
        from policy.diffusion.runtime import load_policy_from_checkpoint
        from policy.pushl.demos import read_demos

        pol = load_policy_from_checkpoint(args.checkpoint)
        if pol.model.inverse is None:
            raise S2RError(f"checkpoint {args.checkpoint}: variant {pol.cfg.variant}, expected ours (an inverse model)")
        if pol.cfg.frame != "world":
            raise S2RError(f"checkpoint {args.checkpoint}: frame = {pol.cfg.frame!r}; this script noises the "
                           "world-frame windows (judge a block-frame checkpoint with `s2r policy eval` or "
                           "benchmarks/policy_handover.py)")
        T = pol.model.diffusion.num_timesteps
        if max(args.t) >= T:
            raise S2RError(f"--t {max(args.t)}: the checkpoint's diffusion has steps 0..{T - 1}")
        demos = sorted(read_demos(args.demos)[0], key=lambda d: d["seed"])[: args.limit]
        res = denoise_errors(pol, demos, args.fraction, args.t, readout_noise=tuple(args.readout_noise))
    except S2RError as exc:
        print(f"policy_denoise: error: {exc}", file=sys.stderr)
        return 2
    res.update({"checkpoint": args.checkpoint, "demos": str(args.demos)})
    if args.json:
        print(json.dumps(res, indent=1))
        return 0

    def fmt(v: list[float]) -> str:
        return " ".join(f"{x:.1f}" for x in v)

    print(f"{res['windows']} windows at f = {args.fraction:g}; actions read from the true future states: "
          f"{fmt(res['inverse_on_true_states'])} (sim units, next {N})")
    print("| t | input noise, next pusher positions | predicted pusher error | action error (inverse read-out) |")
    print("|---|---|---|---|")
    for r in res["by_t"]:
        print(f"| {r['t']} | {fmt(r['input_noise_pusher'])} | {fmt(r['pusher_error'])} | {fmt(r['action_error'])} |")
    for r in res["readout_noise"]:
        print(f"read-out of the true future, pusher positions noised by sigma {r['sigma']:g}: action error "
              f"{fmt(r['action_error'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
