"""The three policy models on one interface: losses on a batch, and a plan from observations.

Sequence layout: a window of ``T_p`` steps starting at the oldest observed step
``t - T_s + 1``; index ``T_s - 1`` is the current step t. The executed actions are those of
indices ``T_s - 1 .. T_s + T_a - 2``.

* ``ours`` / ``ours-no-inv``: diffusion over the states (B, T_p, S); the first ``T_s`` are the
  observation, inpainted. ``ours`` maps the predicted states to actions with the inverse
  model; ``ours-no-inv`` takes the predicted pusher position of step t + 1 as the action of
  step t.
* ``dp``: diffusion over the actions (B, T_p, A) conditioned on the observation (FiLM).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import nn

from policy.diffusion.config import PolicyConfig
from policy.diffusion.gaussian_diffusion import GaussianDiffusion
from policy.diffusion.inverse_dynamics import InverseDynamicsMLP
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.precision import at_precision
from policy.diffusion.unet1d import ConditionalUNet1D


class DiffusionPolicyModel(nn.Module):
    """Networks of one variant plus the diffusion process (normalised units inside)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.diffusion = GaussianDiffusion(cfg.diffusion)
        x_dim = cfg.state_dim if cfg.uses_states else cfg.action_dim
        self.unet = ConditionalUNet1D(x_dim, x_dim * self.diffusion.output_multiplier, cfg.cond_dim, cfg.unet)
        self.inverse = (
            InverseDynamicsMLP(cfg.state_dim, cfg.action_dim, cfg.inverse) if cfg.variant == "ours" else None
        )
        self.register_buffer("entry_weights", self._entry_weights(cfg), persistent=False)
        if cfg.relative_states:
            # gain of the relative states per window step and entry; fitted by the trainer, saved
            # with the weights
            self.register_buffer("relative_gain", torch.ones(cfg.T_p, cfg.state_dim))

    @staticmethod
    def _entry_weights(cfg: PolicyConfig) -> torch.Tensor:
        """Weights of the diffused entries in L_pred: ``pusher_loss_weight`` on the two
        pusher entries of a state, 1 elsewhere (dp diffuses actions: all 1)."""
        if not cfg.uses_states:
            return torch.ones(cfg.action_dim)
        w = torch.ones(cfg.state_dim)
        w[cfg.pusher_index : cfg.pusher_index + 2] = float(cfg.pusher_loss_weight)
        return w

    # ---- the diffused sequence ----------------------------------------------------------
    def to_diffused(self, states: torch.Tensor) -> torch.Tensor:
        """Normalised absolute states (B, T_p or T_s, S) -> the sequence the U-Net diffuses:
        the states themselves, or with ``relative_states`` ``(s_k - s_t) * gain[k]`` (s_t =
        the current step, index ``T_s - 1``; ``gain`` per window step k and entry)."""
        if not self.cfg.relative_states:
            return states
        cur = states[:, self.cfg.T_s - 1 : self.cfg.T_s]
        return (states - cur) * self.relative_gain[: states.shape[1]]

    def from_diffused(self, x: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_diffused`: diffused sequence (B, T, S) and the normalised
        observation (B, T_s, S) -> normalised absolute states (B, T, S)."""
        if not self.cfg.relative_states:
            return x
        return x / self.relative_gain[: x.shape[1]] + obs[:, -1:]

    @torch.no_grad()
    def fit_relative_gain(self, windows: torch.Tensor) -> torch.Tensor:
        """Set ``relative_gain`` (T_p, S) from normalised training windows (N, T_p, S): per
        window step k and entry, 1 / the largest |s_k - s_t| over the windows, so every
        step of the relative sequence spans [-1, 1] (what ``clip_sample`` keeps). The span
        grows with the distance from the current step: on the Push-L plan-start windows
        the pusher's next position is resolved ~10x finer than in absolute units and the
        last step a little coarser (~300 against ~240 sim units per normalised unit). Spans are floored at 1e-3 of a normalised unit (the
        current step itself is always 0). Returns the gain."""
        cur = windows[:, self.cfg.T_s - 1 : self.cfg.T_s]
        span = (windows - cur).abs().amax(dim=0).clamp_min(1e-3)
        self.relative_gain.copy_(1.0 / span)
        return self.relative_gain.clone()

    # ---- helpers ---------------------------------------------------------------------
    def _cond(self, obs: torch.Tensor, frame: torch.Tensor | None = None) -> torch.Tensor | None:
        """The FiLM condition from the normalised observation (B, T_s, S): the flattened
        states, and with ``pusher_relative_cond`` each step's other entries minus the
        pusher's entry of the same axis (B, T_s * (2 S - 2)); with ``frame = "block"`` the
        frame's features (B, 5, :func:`policy.pushl.block_frame.frame_features`; with
        ``goal_condition`` then the goal error, 28 more) last, so
        ``cfg.cond_dim`` entries in all."""
        if not self.cfg.obs_global_cond:
            return None
        if self.cfg.pusher_relative_cond:
            p = self.cfg.pusher_index
            others = torch.cat([obs[..., :p], obs[..., p + 2 :]], dim=-1)  # (B, T_s, S - 2), (u, v) pairs
            rel = others - obs[..., p : p + 2].repeat(1, 1, others.shape[-1] // 2)
            cond = torch.cat([obs, rel], dim=-1).flatten(1)
        else:
            cond = obs.flatten(1)
        if self.cfg.frame != "block":
            return cond
        if frame is None:
            from s2r.core.errors import ConfigError

            raise ConfigError("this policy sees its windows in the block frame: pass the frame's features "
                              "(policy.pushl.block_frame.window_to_frame) or plan through plan_actions")
        return torch.cat([cond, frame.to(cond.dtype)], dim=1)

    def _known_mask(self, batch: int, device: torch.device | str | None = None) -> torch.Tensor | None:
        if not self.cfg.uses_states:
            return None
        m = torch.zeros(1, self.cfg.T_p, 1, dtype=torch.bool, device=device)
        m[:, : self.cfg.T_s] = True
        return m

    # ---- training --------------------------------------------------------------------
    def compute_losses(
        self,
        states: torch.Tensor,
        actions: torch.Tensor,
        t: torch.Tensor,
        noise: torch.Tensor,
        valid: torch.Tensor | None = None,
        perturbation: torch.Tensor | None = None,
        frame: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Per-sample losses (B,) on one normalised batch.

        Returns ``loss`` (diffusion hybrid loss), ``mse``, ``vb`` and, for ``ours``, ``inv``.
        ``noise`` (and ``perturbation``, the input-perturbation xi, needed only when
        ``diffusion.input_perturbation`` > 0) must have the shape of the diffused sequence.
        ``frame``: the windows' frame features (B, 5) when ``cfg.frame = "block"`` (states
        and actions are then already in each window's frame).
        """
        cfg = self.cfg
        obs = states[:, : cfg.T_s]
        x0 = self.to_diffused(states) if cfg.uses_states else actions
        cond = self._cond(obs, frame)
        terms = self.diffusion.training_losses(
            lambda x, tt: self.unet(x, tt, cond), x0, t, noise, self._known_mask(x0.shape[0], x0.device), self.entry_weights,
            perturbation,
        )
        if self.inverse is not None:
            terms["inv"] = self.inverse.sequence_loss(states, actions, valid)
        return terms

    def total_loss(self, terms: dict[str, torch.Tensor], weights: torch.Tensor) -> torch.Tensor:
        """beta * L_pred + (1 - beta) * L_inv (``ours``), else L_pred; ``weights`` are the
        timestep sampler's importance weights."""
        pred = (terms["loss"] * weights).mean()
        if self.inverse is None:
            return pred
        b = self.cfg.beta
        return b * pred + (1.0 - b) * terms["inv"].mean()

    @property
    def default_readout(self) -> str:
        return {"ours": "inverse", "ours-no-inv": "pusher", "dp": "action"}[self.cfg.variant]

    # ---- inference -------------------------------------------------------------------
    @torch.no_grad()
    def plan(
        self,
        obs: torch.Tensor,
        generator: torch.Generator | None = None,
        sampler: str | None = None,
        num_steps: int | None = None,
        temperature: float | None = None,
        net: Callable[..., torch.Tensor] | None = None,
        frame: torch.Tensor | None = None,
        rank: Callable[[torch.Tensor, torch.Tensor], ArrayLike] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Normalised observations (B, T_s, S) -> ``actions`` (B', T_a, A) normalised and the
        raw prediction ``states`` (B', T_p, S) or ``action_seq`` (B', T_p, A); B' = B but
        with a cut (below), whose kept rows of the batch are then ``rows`` (B',).

        ``net``: a stand-in for ``self.unet`` with the same call signature (a traced copy,
        already at ``diffusion.precision``); None runs ``self.unet`` at that precision.
        ``frame``: the frame features (B, 5) of a block-frame policy, whose observations
        are then in that frame (:meth:`plan_actions` does both).
        ``rank``: (normalised predicted states (b, T_p, S), their rows of the batch (b,))
        -> goal distances (b,); given, with ``diffusion.candidates_kept`` below
        ``num_candidates`` = n (the batch holds each observation's n candidates adjacent),
        the candidates are cut to the ``kept_candidates`` nearest the goal after
        ``diffusion.cut_after_steps`` denoising steps (ties: the first)."""
        cfg = self.cfg
        B = obs.shape[0]
        cond = self._cond(obs, frame)
        unet = net if net is not None else at_precision(self.unet, cfg.diffusion.precision)
        live = {"cond": cond, "rows": torch.arange(B)}  # narrowed by the cut
        if cond is None:
            fn = lambda x, tt: unet(x, tt)  # noqa: E731
        else:
            fn = lambda x, tt: unet(x, tt, live["cond"])  # noqa: E731
        first = cfg.T_s - 1
        if cfg.uses_states:
            n, kept = cfg.diffusion.num_candidates, cfg.diffusion.kept_candidates
            cut = None
            if rank is not None and kept < n:
                def cut(x0: torch.Tensor) -> torch.Tensor:
                    d = torch.as_tensor(np.asarray(rank(self.from_diffused(x0, obs), live["rows"]), dtype=float))
                    best = d.reshape(-1, n).argsort(dim=1, stable=True)[:, :kept]
                    rows = (best + torch.arange(0, B, n)[:, None]).flatten()
                    live["rows"] = rows
                    if cond is not None:
                        live["cond"] = cond[rows]
                    return rows
            known = torch.zeros(B, cfg.T_p, cfg.state_dim)
            known[:, : cfg.T_s] = self.to_diffused(obs)
            x = self.diffusion.sample(
                fn, (B, cfg.T_p, cfg.state_dim), generator, known, self._known_mask(B), sampler, num_steps, temperature,
                cut_after=cfg.diffusion.cut_after_steps, cut=cut,
            )
            states = self.from_diffused(x, obs[live["rows"]])
            out = {"states": states}
            if len(live["rows"]) < B:
                out["rows"] = live["rows"]
            out["pusher_next"] = states[:, first + 1 : first + 1 + cfg.T_a, cfg.pusher_index : cfg.pusher_index + 2]
            if self.inverse is not None:
                win = self.inverse.windows(states)  # window j -> action of step j + T_h - 1
                j0 = first - (cfg.inverse.T_h - 1)
                out["actions"] = self.inverse(win[:, j0 : j0 + cfg.T_a])
            return out
        seq = self.diffusion.sample(fn, (B, cfg.T_p, cfg.action_dim), generator, None, None, sampler, num_steps, temperature)
        return {"action_seq": seq, "actions": seq[:, first : first + cfg.T_a]}

    def plan_world(
        self,
        obs_raw: torch.Tensor,
        state_norm: Normalizer,
        action_norm: Normalizer,
        generator: torch.Generator | None = None,
        readout: str | None = None,
        with_states: bool = False,
        **kw,
    ) -> dict[str, torch.Tensor]:
        """Raw observations (B, T_s, S) in sim units -> every sampled plan in the world frame,
        sim units, before any ranking (a block-frame policy turns its observations into the
        frame of the block nearest the pusher, and its plans back):

        - ``actions`` (B', T_a, A): each plan's T_a actions;
        - ``states`` (B', T_p, S): each plan's predicted states (state variants, when
          ``with_states`` or ``diffusion.num_candidates`` > 1);
        - ``per_obs``: how many plans each observation kept (adjacent rows): n =
          ``diffusion.num_candidates``, or the cut's ``candidates_kept``; B' = B x ``per_obs``.

        ``readout`` as :meth:`plan_actions`; ``kw`` go to :meth:`plan`."""
        readout = self._checked_readout(readout)
        n = self.cfg.diffusion.num_candidates
        B = len(obs_raw)
        if n > 1:  # every observation n times, one batch: (B n, T_s, S)
            obs_raw = obs_raw.repeat_interleave(n, dim=0)
        if self.cfg.frame != "block":
            def world(states_n: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
                return state_norm.unnormalize(states_n)

            out = self.plan(state_norm.normalize(obs_raw), generator, rank=self._ranker(world) if n > 1 else None, **kw)
        else:
            from policy.pushl.block_frame import from_frame_points, states_from_frame, window_to_frame

            obs_f, _, feats, pose, j = window_to_frame(obs_raw, goal=self.cfg.goal_condition)

            def world(states_n: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
                return states_from_frame(state_norm.unnormalize(states_n).double(), j[rows], pose[rows].double())

            out = self.plan(state_norm.normalize(obs_f), generator, frame=feats,
                            rank=self._ranker(world) if n > 1 else None, **kw)
        rows = out.get("rows", torch.arange(len(obs_raw)))  # the batch rows planned to the end
        acts = self.readout_actions(out, state_norm, action_norm, readout)
        if self.cfg.frame == "block":
            acts = from_frame_points(acts.double(), pose[rows].double()).to(acts.dtype)
        res = {"actions": acts, "per_obs": len(rows) // B}
        if "states" in out and (with_states or n > 1):
            res["states"] = world(out["states"], rows)
        return res

    def plan_actions(
        self,
        obs_raw: torch.Tensor,
        state_norm: Normalizer,
        action_norm: Normalizer,
        generator: torch.Generator | None = None,
        readout: str | None = None,
        **kw,
    ) -> torch.Tensor:
        """Raw observations (B, T_s, S) in sim units -> T_a raw actions (B, T_a, A), sim units
        (world frame; a block-frame policy turns its observations into the frame of the
        block nearest the pusher and its actions back: :meth:`plan_world`). With
        ``diffusion.num_candidates`` = n > 1 each observation's n sampled plans are ranked by
        :meth:`best_candidates`.

        ``readout``: ``"inverse"`` (ours), ``"pusher"`` (predicted pusher positions; the
        ours-no-inv read-out, also usable on an ``ours`` model) or ``"action"`` (dp);
        None = the variant's own.
        """
        out = self.plan_world(obs_raw, state_norm, action_norm, generator, readout, **kw)
        if self.cfg.diffusion.num_candidates == 1:
            return out["actions"]
        return self.best_candidates(out["actions"], out["states"], out["per_obs"])

    def _ranker(self, world: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]) -> Callable:
        """The ``rank`` of :meth:`plan`: normalised predicted states and their rows -> the goal
        distances (:meth:`final_goal_distance`) of ``world``'s world-frame states."""
        return lambda states_n, rows: self.final_goal_distance(world(states_n, rows))

    def final_goal_distance(self, states: torch.Tensor) -> np.ndarray:
        """Predicted world states (B, T, S), sim units -> the goal distance (B,) of each
        plan's last state (:func:`policy.pushl.goal_distance.goal_distance`, sim units): the
        one score the candidates are ranked by, at the cut and at the end."""
        from policy.pushl.goal_distance import goal_distance

        return goal_distance(states[:, -1, : self.cfg.pusher_index])

    def best_candidates(self, actions: torch.Tensor, states: torch.Tensor, n: int) -> torch.Tensor:
        """Of ``n`` candidate plans per observation (world frame, sim units: actions (B n, T_a,
        A), predicted states (B n, T_p, S), each observation's n candidates adjacent), the
        actions (B, T_a, A) of the one whose predicted block keypoints at the end of the
        horizon lie nearest the goal (:meth:`final_goal_distance`; ties: the first)."""
        dist = torch.as_tensor(self.final_goal_distance(states)).reshape(-1, n)
        best = dist.argmin(dim=1)
        return actions.reshape(-1, n, *actions.shape[1:])[torch.arange(len(best)), best]

    def _checked_readout(self, readout: str | None) -> str:
        readout = readout or self.default_readout
        if readout == "inverse" and self.inverse is None or readout == "pusher" and not self.cfg.uses_states:
            from s2r.core.errors import ConfigError

            raise ConfigError(f"read-out {readout!r} is not available for variant {self.cfg.variant}")
        return readout

    def readout_actions(
        self, out: dict[str, torch.Tensor], state_norm: Normalizer, action_norm: Normalizer, readout: str | None = None
    ) -> torch.Tensor:
        """The T_a raw actions (B, T_a, A), sim units, of a :meth:`plan` output (see
        :meth:`plan_actions` for ``readout``)."""
        readout = self._checked_readout(readout)
        if readout == "pusher":
            # predicted pusher positions, back to sim units (state normaliser, pusher entries)
            sub = Normalizer(
                state_norm.offset[self.cfg.pusher_index : self.cfg.pusher_index + 2],
                state_norm.scale[self.cfg.pusher_index : self.cfg.pusher_index + 2],
            )
            return sub.unnormalize(out["pusher_next"])
        return action_norm.unnormalize(out["actions"])
