"""Configuration dataclasses of the diffusion policies (kept apart from the modelling code).

Three variants share one trainer and one data pipeline:

* ``ours``        — state diffusion over ``T_p`` future states (observed ``T_s`` states
                    inpainted) + an inverse-dynamics MLP that turns predicted states into
                    actions (Chen et al., ICRA 2025).
* ``ours-no-inv`` — the same state diffusion; actions are read from the predicted pusher
                    positions (no inverse model).
* ``dp``          — Diffusion Policy: action diffusion over ``T_p`` actions conditioned on
                    the ``T_s`` observed states.

Units: states are Push-L observations (30,) in sim units: 14 + 14 keypoint coordinates of
L0 / L1 then the pusher centre (u, v); actions are absolute pusher targets (u, v) in sim
units. Everything the networks see is normalised per dimension to [-1, 1].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

VARIANTS: tuple[str, ...] = ("ours", "ours-no-inv", "dp")
#: Frames a policy may see its windows in (``PolicyConfig.frame``).
FRAMES: tuple[str, ...] = ("world", "block")


@dataclass
class UNetConfig:
    """Temporal 1D conv U-Net.

    Attributes:
        down_dims: channels per resolution level (the horizon halves between levels). The
            first level must be wider than the diffused vector (30 state entries): at 16 or
            32 channels the state variants could not even overfit a toy set; (64, 128) did
            as well as (64, 128, 256) at 40% of the cost.
        kernel_size: temporal conv kernel.
        n_groups: GroupNorm groups.
        step_embed_dim: width of the sinusoidal diffusion-step embedding.
        activation: ``"silu"`` or ``"mish"`` (Diffusion Policy's; ~3x dearer on CPU).
        cond_encoder_dims: widths of an MLP that encodes the flattened observation (the
            global condition) before it joins the step embedding in every block's FiLM
            layer; () = none, the normalised observation enters as it is (the paper's and
            Diffusion Policy's low-dimensional setting). Each FiLM layer is one linear map
            of its condition, so without an encoder the observation can act on the features
            only through an affine map of each entry; the encoder gives the conditioning
            the nonlinear features a plain MLP regression learns.
    """

    down_dims: tuple[int, ...] = (64, 128)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 64
    activation: str = "silu"
    cond_encoder_dims: tuple[int, ...] = ()


@dataclass
class DiffusionConfig:
    """DDPM training and sampling.

    Attributes:
        num_train_timesteps: diffusion steps T of the forward process.
        beta_schedule: ``"cosine"`` (improved DDPM) or ``"linear"``.
        prediction_type: what the network's mean output regresses: ``"epsilon"`` (the
            paper's), ``"sample"`` (x_0, as Diffuser) or ``"v"`` (sqrt(ab) eps - sqrt(1-ab) x_0).
            Default ``"v"``: after 500 steps on the Push-L demos, DDIM-8 plans with v were
            closer to the demonstrations than with epsilon (keypoints 12 vs 27 units,
            pusher 29 vs 38, temperature 0.5); with epsilon any error of the eps output is
            amplified by sqrt(1 / alpha_bar) (2000x at the last cosine step).
        learn_sigma: learned-range variance (the network also outputs v; improved DDPM).
        vlb_weight: lambda of L_hybrid = L_simple + lambda * T * L_t (L_t = the sampled
            variational-bound term, computed from the same forward pass).
        timestep_sampler: ``"loss-aware"`` (importance sampling on the loss second moment),
            ``"uniform"``, or ``"inference-steps"`` (uniform over the training timesteps
            that ``num_inference_steps`` respaced steps visit, weight 1; see
            :mod:`policy.diffusion.timestep_sampler`).
        sampler: ``"ddim"``, ``"ddpm"`` or ``"dpmpp2m"`` (DPM-Solver++(2M): DDIM's ODE at
            second order, deterministic) at inference. The shipped ``ours.pt`` samples
            with ``"dpmpp2m"`` in 6 steps since session 34 (validation seeds 7750-7999: 209 of
            250 against DDIM x8's 192, at 6 U-Net passes a planning call instead of 8).
        num_inference_steps: denoising steps at inference (respaced schedule).
        init_noise_temperature: x_T = temperature * N(0, I).
        clip_sample: clip the predicted x_0 to [-1, 1] at every step.
        ddim_eta: DDIM stochasticity (0 = deterministic, 1 = the DDPM posterior variance;
            ``sampler: ddim`` only).
        input_perturbation: gamma of input perturbation (Ning et al. 2023, "DDPM-IP"; the
            authors' ``input_perturbation: 0.1``); 0 = off. The network sees
            ``x_t = sqrt(ab) x_0 + sqrt(1 - ab) (eps + gamma xi)`` (xi ~ N(0, I), drawn
            from the trainer's generator only when gamma > 0) while its target stays the
            one of the UNperturbed ``x_t``: eps, x_0, or v = sqrt(ab) eps - sqrt(1 - ab) x_0
            with the clean eps (diffusers' convention, ``get_velocity(x_0, eps, t)``).
            The perturbation stands in for the error the sampler's own earlier steps leave
            in x_t, so every target is the one of the true x_t the perturbed input
            approximates. Training only; a resumed run may change it.
        t0_term: decoder likelihood of the t = 0 variational term: ``"gaussian"`` (the
            continuous density, today's; can be negative: with sigma ~0.025 it reaches
            about -5 bits per entry and the loss-aware sampler then over-draws t = 0) or
            ``"discretized"`` (improved DDPM's discretised Gaussian: the probability of the
            bin of width ``t0_bin_width`` around x_0, the two edge bins open to -inf /
            +inf; a probability, so its NLL is >= 0). Training only.
        t0_bin_width: bin width of the discretised t = 0 likelihood, in normalised units
            (data in [-1, 1]). Default 2/255, improved DDPM's 8-bit grid: the normaliser
            maps each Push-L coordinate's span (about 400-500 sim units) onto 2, so a bin
            is about 1.6-2 sim units, finer than anything the task resolves (a block
            8 units off already fails the coverage test; the PD pusher lags by several
            units). With sigma >> width the term is the continuous NLL + log2(1 / width)
            (= +7 bits per entry at 2/255). Training only.
        num_candidates: plans sampled per planning call (one batch); with more than 1 the
            plan whose predicted block keypoints at the end of the horizon lie nearest the
            goal (:func:`policy.pushl.goal_distance.goal_distance`) is executed: best-of-N
            planning with the state model, which only the state variants (ours,
            ours-no-inv) can do (dp predicts no states). Inference only; 1 = a single
            sample, the paper's. Session 18 (validation seeds 5000-5099, the block-frame
            ``ours`` of 30000 steps): 8 candidates at temperature 1 solve 9/100 (scores
            0.808 / 0.821), one plan 1/100 (0.376 / 0.384); ``benchmarks/policy_levers.md``.
        candidates_kept: with ``num_candidates`` = n > 1, the most of each call's n plans
            that are denoised to the end (0 = all n, the default; at most n). After ``cut_after_steps``
            denoising steps the plans are ranked by the goal distance of their predicted
            clean sequence's last state (the ranking of ``num_candidates``) and only the
            best ``candidates_kept`` go on, so the later U-Net passes run on a smaller
            batch; the final choice is among those. Inference only. Session 22
            (validation seeds 5000-5099, the shipped checkpoint, 8 candidates, 8 DDIM
            steps): 4 kept after 4 steps solve 41/100 (scores 0.872 / 0.831), all 8 42/100
            (0.865 / 0.820).
        cut_after_steps: the denoising steps run on all candidates before the cut
            (``candidates_kept``); in [1, ``num_inference_steps`` - 1] to have an effect (a
            cut at or after the last step is no cut).
        precision: the U-Net's arithmetic at inference, ``"fp32"`` (as trained) or
            ``"bf16"`` (CPU bfloat16 autocast; faster on a CPU with native bfloat16, about
            0.6% off fp32's output; :mod:`policy.diffusion.precision`). Inference only;
            :class:`policy.diffusion.runtime.DiffusionPolicy` plans in fp32 on a CPU without
            native bfloat16.
    """

    num_train_timesteps: int = 100
    beta_schedule: str = "cosine"
    prediction_type: str = "v"
    learn_sigma: bool = True
    vlb_weight: float = 0.001
    timestep_sampler: str = "loss-aware"
    sampler: str = "ddim"
    num_inference_steps: int = 8
    init_noise_temperature: float = 0.5
    clip_sample: bool = True
    ddim_eta: float = 0.0
    input_perturbation: float = 0.0
    t0_term: str = "gaussian"
    t0_bin_width: float = 2.0 / 255.0
    num_candidates: int = 1
    candidates_kept: int = 0
    cut_after_steps: int = 4
    precision: str = "fp32"

    @property
    def kept_candidates(self) -> int:
        """Plans per planning call denoised to the end: ``candidates_kept`` capped at
        ``num_candidates`` (0 = all)."""
        n = self.num_candidates
        return min(self.candidates_kept, n) if self.candidates_kept else n

    def validate(self) -> None:
        """Raise :class:`s2r.core.errors.ConfigError` naming the first bad field."""
        from s2r.core.errors import ConfigError

        def finite(name: str, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> None:
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
            if not ok:
                lb, rb = "(" if lo_open else "[", ")" if hi_open else "]"
                raise ConfigError(f"diffusion.{name} = {v!r}: expected a number in {lb}{lo:g}, {hi:g}{rb}")

        for name, allowed in (("beta_schedule", ("cosine", "linear")), ("prediction_type", PREDICTION_TYPES),
                              ("timestep_sampler", TIMESTEP_SAMPLERS), ("sampler", SAMPLERS),
                              ("t0_term", T0_TERMS), ("precision", PRECISIONS)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"diffusion.{name} = {getattr(self, name)!r}: expected one of {', '.join(allowed)}")
        for name in ("num_train_timesteps", "num_inference_steps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"diffusion.{name} = {v!r}: expected an integer >= 1")
        v = self.num_candidates
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= MAX_CANDIDATES:
            raise ConfigError(f"diffusion.num_candidates = {v!r}: expected an integer in [1, {MAX_CANDIDATES}] "
                              "(plans sampled per planning call)")
        v = self.candidates_kept
        if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= MAX_CANDIDATES:
            raise ConfigError(f"diffusion.candidates_kept = {v!r}: expected an integer in [0, {MAX_CANDIDATES}] "
                              "(the most plans denoised to the end; 0 = all)")
        v = self.cut_after_steps
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ConfigError(f"diffusion.cut_after_steps = {v!r}: expected an integer >= 1 (denoising steps "
                              "before the candidates are cut)")
        finite("vlb_weight", 0.0, math.inf, hi_open=True)
        finite("init_noise_temperature", 0.0, math.inf, hi_open=True)
        finite("ddim_eta", 0.0, 1.0)
        finite("input_perturbation", 0.0, 1.0)
        finite("t0_bin_width", 0.0, 2.0, lo_open=True)


#: most plans one planning call may sample (``DiffusionConfig.num_candidates``)
MAX_CANDIDATES = 256
#: training timestep laws (``DiffusionConfig.timestep_sampler``)
TIMESTEP_SAMPLERS: tuple[str, ...] = ("loss-aware", "uniform", "inference-steps")

#: what the U-Net's mean output regresses (``DiffusionConfig.prediction_type``)
PREDICTION_TYPES: tuple[str, ...] = ("epsilon", "sample", "v")
#: inference samplers of :meth:`policy.diffusion.gaussian_diffusion.GaussianDiffusion.sample`
SAMPLERS: tuple[str, ...] = ("ddim", "ddpm", "dpmpp2m")
#: inference arithmetic of the U-Net (``DiffusionConfig.precision``; :mod:`policy.diffusion.precision`)
PRECISIONS: tuple[str, ...] = ("fp32", "bf16")
#: decoder likelihoods of the t = 0 variational term
T0_TERMS: tuple[str, ...] = ("gaussian", "discretized")
#: which demonstration windows are trained on (``TrainConfig.windows``): every start, or
#: only those whose labelled step is a plan start of the expert (``plan_start``)
WINDOW_SETS: tuple[str, ...] = ("all", "plan-starts")


def with_sampling(
    cfg: DiffusionConfig,
    sampler: str | None = None,
    num_steps: int | None = None,
    temperature: float | None = None,
    eta: float | None = None,
    candidates: int | None = None,
    kept: int | None = None,
    cut_after: int | None = None,
    precision: str | None = None,
) -> DiffusionConfig:
    """``cfg`` with the inference settings replaced where given (None keeps the config's);
    the training settings are untouched, so any checkpoint can be sampled differently
    without retraining.

    Args:
        sampler: ``"ddim"``, ``"ddpm"`` or ``"dpmpp2m"``.
        num_steps: denoising steps (>= 1; a respaced schedule when below the training T).
        temperature: x_T = temperature * N(0, I) (finite, >= 0).
        eta: DDIM stochasticity in [0, 1]; only with the ddim sampler (DDPM draws from its
            own, learned-range posterior variance).
        candidates: plans sampled per call, the one nearest the goal executed (>= 1; see
            :attr:`DiffusionConfig.num_candidates`).
        kept: candidates denoised to the end (0 = all; see
            :attr:`DiffusionConfig.candidates_kept`).
        cut_after: denoising steps before the cut (>= 1).
        precision: the U-Net's inference arithmetic, ``"fp32"`` or ``"bf16"``
            (:attr:`DiffusionConfig.precision`).

    Raises:
        ConfigError: a value out of range, or ``eta`` for the ddpm sampler.
    """
    from s2r.core.errors import ConfigError

    over: dict[str, Any] = {}
    if sampler is not None:
        over["sampler"] = sampler
    if num_steps is not None:
        over["num_inference_steps"] = num_steps
    if temperature is not None:
        over["init_noise_temperature"] = float(temperature)
    if eta is not None:
        over["ddim_eta"] = float(eta)
    if candidates is not None:
        over["num_candidates"] = candidates
    if kept is not None:
        over["candidates_kept"] = kept
    if cut_after is not None:
        over["cut_after_steps"] = cut_after
    if precision is not None:
        over["precision"] = precision
    out = dataclasses.replace(cfg, **over)
    out.validate()
    if eta is not None and eta > 0 and out.sampler != "ddim":
        raise ConfigError(f"eta = {eta:g} applies to the ddim sampler only (this one samples with {out.sampler})")
    return out


@dataclass
class InverseDynamicsConfig:
    """a_t = f(s_{t-T_h+1..t}, s_{t+1..t+T_f}).

    Attributes:
        T_h: past (and current) states in the input.
        T_f: future states in the input.
        hidden_dims: MLP widths.
        activation: ``"silu"`` or ``"mish"``.
    """

    T_h: int = 1
    T_f: int = 2
    hidden_dims: tuple[int, ...] = (256, 256)
    activation: str = "silu"


@dataclass
class PolicyConfig:
    """One policy: variant, horizons, sizes (defaults: the paper's Push-L row).

    Attributes:
        variant: one of :data:`VARIANTS`.
        T_s: observed states (history) given to the model.
        T_a: actions executed per plan.
        T_p: prediction horizon (states for ours, actions for dp); the window starts at
            the oldest observed step ``t - T_s + 1``.
        state_dim: length of a state (Push-L observation: 30).
        action_dim: length of an action (2).
        pusher_index: first of the two state entries holding the pusher (u, v) (ours-no-inv
            reads its actions there).
        obs_global_cond: also feed the flattened observed states to the U-Net through
            FiLM (besides inpainting for the state variants; the only conditioning of dp).
        beta: loss = beta * L_pred + (1 - beta) * L_inv (ours only).
        pusher_loss_weight: weight of the two pusher entries in L_pred (ours, ours-no-inv;
            the other 28 keypoint entries weigh 1, a weighted mean). 1 = the paper's plain
            mean, where the pusher is 1/15 of the loss although the executed actions come
            from it. A training-only setting: a resumed run may change it.
        relative_states: state variants only: diffuse every state of the window relative to
            the current one, ``(s_k - s_t) * gain[k]`` in normalised units (``gain`` per
            window step k and entry, fitted on the training windows so the largest
            difference of each is 1: see
            :meth:`policy.diffusion.model.DiffusionPolicyModel.fit_relative_gain`), instead
            of the absolute normalised states (~240 sim units per normalised unit). The
            near steps, which the inverse model reads the executed actions from, are then
            resolved ~10x finer, so the same noise level and the same network error are
            finer on the table; the observation stays absolute in the FiLM condition. The
            plan is turned back into absolute states before the read-out.
        pusher_relative_cond: also feed the FiLM condition every observed keypoint entry
            minus the pusher's entry of the same axis (normalised units, per observed step):
            where each keypoint is from the pusher. In a nearest-neighbour lookup of the
            demonstrations that metric lifts the closed loop from 0.198 to 0.49 (session
            15). FiLM applies the activation to each condition entry before its linear map,
            so the plain condition offers the U-Net such differences only through its
            layers. Measured for ``ours`` (session 15, 200 demonstrations, 10000 steps):
            0.260 against 0.274 on seeds 5000-5049, so it stays off. Needs
            ``obs_global_cond``; the layout is keypoint (u, v) pairs with the pusher's pair
            at ``pusher_index``.
        frame: ``"world"`` (the table's frame) or ``"block"``: every window (observed
            and predicted states, actions) is seen from the block nearest the pusher at the
            current step (:mod:`policy.pushl.block_frame`: turned into that block's frame,
            its keypoints first), and the FiLM condition also gets that block's pose and
            index (5 numbers); the plan's actions are turned back to the world before they
            leave the model. A push is then one pattern wherever the block lies. Measured
            beside the world frame (session 16, 200 demonstrations, seeds 5000-5049, no
            successes either way): ``ours`` 0.350 / 0.331 against 0.270 / 0.274 at steps
            8000 / 10000; the plain MLP 0.35-0.43 against 0.22-0.28. Needs the Push-L layout
            (``state_dim`` 30, pusher at 28) and ``obs_global_cond``.
        goal_condition: with ``frame = "block"``, the FiLM condition also gets the goal
            error of the current step in the frame
            (:func:`policy.pushl.block_frame.goal_features`: each keypoint's offset to the
            nearer goal tiling, asinh-compressed; 28 numbers). The block frame hides the
            goal behind the frame's world pose; near the goal the last few units of the
            insertion are then a small nonlinear function of that pose. Measured (session 20,
            200 demonstrations, 10000 steps, 8 candidates at temperature 1, validation seeds
            5000-5099; ``benchmarks/policy_levers.md``): 17/100, scores 0.820 / 0.824, against
            5/100, 0.756 / 0.793 without it; 30000 steps 42/100, 0.865 / 0.820 (without it,
            session 18: 9/100), the shipped ``fixtures/policy/ours.pt``.
    """

    variant: str = "ours"
    T_s: int = 2
    T_a: int = 4
    T_p: int = 16
    state_dim: int = 30
    action_dim: int = 2
    pusher_index: int = 28
    obs_global_cond: bool = True
    beta: float = 0.5
    pusher_loss_weight: float = 1.0
    relative_states: bool = False
    pusher_relative_cond: bool = False
    frame: str = "world"
    goal_condition: bool = False
    unet: UNetConfig = field(default_factory=UNetConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    inverse: InverseDynamicsConfig = field(default_factory=InverseDynamicsConfig)

    def validate(self) -> None:
        """Raise :class:`s2r.core.errors.ConfigError` if the horizons do not fit together."""
        from s2r.core.errors import ConfigError

        if self.variant not in VARIANTS:
            raise ConfigError(f"policy variant {self.variant!r}: expected one of {', '.join(VARIANTS)}")
        if self.T_s < 1 or self.T_a < 1:
            raise ConfigError(f"T_s = {self.T_s}, T_a = {self.T_a}: both must be >= 1")
        levels = len(self.unet.down_dims) - 1
        if self.T_p % (2**levels) != 0:
            raise ConfigError(f"T_p = {self.T_p} must be divisible by 2^{levels} (U-Net levels)")
        last = self.T_s - 1 + self.T_a - 1  # index of the last executed action in the window
        need = last + (self.inverse.T_f if self.variant == "ours" else 1 if self.variant == "ours-no-inv" else 0)
        if need > self.T_p - 1:
            raise ConfigError(
                f"T_p = {self.T_p} too short: variant {self.variant} with T_s = {self.T_s}, T_a = {self.T_a}, "
                f"T_f = {self.inverse.T_f} needs index {need} of the prediction"
            )
        if self.relative_states and not self.uses_states:
            raise ConfigError(f"relative_states applies to the state variants (ours, ours-no-inv), not {self.variant}")
        if self.variant == "dp" and not self.obs_global_cond:
            raise ConfigError("variant dp needs obs_global_cond = True (its only conditioning)")
        if not self.pusher_loss_weight > 0:
            raise ConfigError(f"pusher_loss_weight = {self.pusher_loss_weight}: must be > 0")
        enc = tuple(self.unet.cond_encoder_dims)
        if enc and not all(isinstance(c, int) and not isinstance(c, bool) and c >= 1 for c in enc):
            raise ConfigError(f"unet.cond_encoder_dims = {enc!r}: expected widths that are integers >= 1")
        if enc and not self.obs_global_cond:
            raise ConfigError("unet.cond_encoder_dims needs obs_global_cond = True (it encodes that condition)")
        if self.pusher_relative_cond and not self.obs_global_cond:
            raise ConfigError("pusher_relative_cond needs obs_global_cond = True (it extends that condition)")
        if self.pusher_relative_cond and (self.state_dim % 2 or self.pusher_index % 2
                                          or not 0 <= self.pusher_index <= self.state_dim - 2):
            raise ConfigError(f"pusher_relative_cond needs (u, v) pairs: state_dim = {self.state_dim} and "
                              f"pusher_index = {self.pusher_index} must be even, the pusher's pair inside the state")
        if self.frame not in FRAMES:
            raise ConfigError(f"frame = {self.frame!r}: expected one of {', '.join(FRAMES)}")
        if self.frame == "block":
            from policy.pushl.block_frame import KEYPOINT_WIDTH, STATE_WIDTH

            if self.state_dim != STATE_WIDTH or self.pusher_index != KEYPOINT_WIDTH:
                raise ConfigError(f"frame = 'block' needs the Push-L layout (state_dim = {STATE_WIDTH}, pusher_index "
                                  f"= {KEYPOINT_WIDTH}), not state_dim = {self.state_dim}, pusher_index = "
                                  f"{self.pusher_index}")
            if not self.obs_global_cond:
                raise ConfigError("frame = 'block' needs obs_global_cond = True (the frame's pose enters that condition)")
        if self.goal_condition and self.frame != "block":
            raise ConfigError(f"goal_condition needs frame = 'block' (the goal error is read in the block's frame), "
                              f"not frame = {self.frame!r}")
        if self.diffusion.num_candidates > 1:
            from policy.pushl.block_frame import KEYPOINT_WIDTH, STATE_WIDTH

            if not self.uses_states:
                raise ConfigError(f"diffusion.num_candidates = {self.diffusion.num_candidates}: ranking plans needs "
                                  f"predicted states; variant {self.variant} predicts actions only (use 1)")
            if self.state_dim != STATE_WIDTH or self.pusher_index != KEYPOINT_WIDTH:
                raise ConfigError(f"diffusion.num_candidates = {self.diffusion.num_candidates}: plans are ranked by "
                                  f"the Push-L goal distance, which needs the Push-L layout (state_dim = "
                                  f"{STATE_WIDTH}, pusher_index = {KEYPOINT_WIDTH})")
        if self.inverse.T_h > self.T_s:
            raise ConfigError(f"T_h = {self.inverse.T_h} must not exceed T_s = {self.T_s}")
        self.diffusion.validate()

    @property
    def cond_dim(self) -> int:
        """Length of the U-Net's global condition (0 without ``obs_global_cond``)."""
        if not self.obs_global_cond:
            return 0
        per_step = self.state_dim + (self.state_dim - 2 if self.pusher_relative_cond else 0)
        if self.frame != "block":
            return self.T_s * per_step
        from policy.pushl.block_frame import FRAME_FEATURES, GOAL_FEATURES

        return self.T_s * per_step + FRAME_FEATURES + (GOAL_FEATURES if self.goal_condition else 0)

    @property
    def uses_states(self) -> bool:
        """True when the diffusion model predicts states (ours, ours-no-inv)."""
        return self.variant in ("ours", "ours-no-inv")


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping.

    Attributes:
        steps: total optimiser steps.
        batch_size: windows per step.
        lr: peak AdamW learning rate (linear warm-up, then cosine decay to 0).
        warmup_steps: warm-up length.
        weight_decay: AdamW weight decay.
        grad_clip: max gradient norm (0 = off).
        ema_max_decay: EMA decay cap (see :func:`policy.diffusion.ema.ema_decay`).
        ema_power: 0 = today's EMA warm-up, decay = min(cap, (1 + n) / (10 + n)); > 0 =
            the Diffusion Policy / diffusers ``EMAModel`` power warm-up,
            decay = min(cap, 1 - (1 + n)^-power) (n = EMA updates done; the authors' use
            power 0.75 with cap 0.9999). Must match on resume.
        adam_betas: AdamW (beta1, beta2), each in [0, 1) (the authors': (0.95, 0.999)).
        checkpoint_every: write ``last.pt`` every this many steps.
        snapshot_every: keep an EMA-only ``ema_<step>.pt`` every this many steps (0 = off).
        eval_every: closed-loop evaluation every this many steps (0 = off).
        eval_episodes: episodes per periodic evaluation.
        eval_seed_start: first seed of the periodic evaluation (kept apart from the test seeds).
        eval_max_steps: step limit of a periodic-evaluation episode.
        log_every: log line every this many steps.
        seed: RNG seed (data order, timesteps, noise).
        num_threads: torch threads during training.
        augment: ``"none"`` or ``"rot180"`` (training windows turned by pi about the goal
            rectangle's centre with probability 1/2, where the turned copy stays inside the
            arena; see :class:`policy.diffusion.dataset.WindowSampler`).
        extra_fraction: share of each batch drawn from the collected (DAgger) windows of
            ``--extra-data`` (0 = uniform over all windows, so a source weighs by its window
            count; a rollout of L steps gives only ~L / T_a windows against ~L of a
            demonstration). Must lie in [0, 1).
        windows: ``"all"`` demonstration windows, or ``"plan-starts"``: only those whose
            labelled step is one where the expert planned from the state (needs the
            demonstrations' ``plan_start``; see :class:`policy.diffusion.dataset.WindowSampler`).
    """

    steps: int = 20000
    batch_size: int = 128
    lr: float = 1e-3
    warmup_steps: int = 200
    weight_decay: float = 1e-6
    grad_clip: float = 1.0
    ema_max_decay: float = 0.999
    ema_power: float = 0.0
    adam_betas: tuple[float, float] = (0.9, 0.999)
    checkpoint_every: int = 1000
    snapshot_every: int = 2000
    eval_every: int = 2000
    eval_episodes: int = 3
    eval_seed_start: int = 1000
    eval_max_steps: int = 500
    log_every: int = 50
    seed: int = 0
    num_threads: int = 1
    augment: str = "none"
    extra_fraction: float = 0.0
    windows: str = "all"

    def validate(self) -> None:
        """Raise :class:`s2r.core.errors.ConfigError` if the EMA or AdamW settings are out of range."""
        from s2r.core.errors import ConfigError

        def ok(v: Any, lo: float, hi: float) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v < hi

        if self.windows not in WINDOW_SETS:
            raise ConfigError(f"windows = {self.windows!r}: expected one of {', '.join(WINDOW_SETS)}")
        if not ok(self.extra_fraction, 0.0, 1.0):
            raise ConfigError(f"extra_fraction = {self.extra_fraction!r}: expected a number in [0, 1)")
        if not ok(self.ema_max_decay, 0.0, 1.0):
            raise ConfigError(f"ema_max_decay = {self.ema_max_decay!r}: expected a number in [0, 1)")
        if not ok(self.ema_power, 0.0, math.inf):
            raise ConfigError(f"ema_power = {self.ema_power!r}: expected a finite number >= 0 (0 = off)")
        betas = tuple(self.adam_betas)
        if len(betas) != 2 or not all(ok(b, 0.0, 1.0) for b in betas):
            raise ConfigError(f"adam_betas = {self.adam_betas!r}: expected two numbers in [0, 1)")


def with_overrides(cfg: Any, overrides: dict[str, Any]) -> Any:
    """A copy of dataclass ``cfg`` with ``overrides`` applied; a key ``"sub.field"`` replaces
    one field of the nested dataclass ``cfg.sub`` (the rest of it is kept)."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if "." in key:
            sub, name = key.split(".", 1)
            nested.setdefault(sub, {})[name] = value
        else:
            top[key] = value
    out = dataclasses.replace(cfg, **top)
    for sub, over in nested.items():
        out = dataclasses.replace(out, **{sub: with_overrides(getattr(out, sub), over)})
    return out


def lookup(data: dict[str, Any], key: str) -> Any:
    """``data["a"]["b"]`` for ``key = "a.b"`` (a plain dict of :func:`to_dict`; None if absent)."""
    for part in key.split("."):
        if not isinstance(data, dict) or part not in data:
            return None
        data = data[part]
    return data


def to_dict(cfg: Any) -> dict[str, Any]:
    """A dataclass (nested) as plain python (tuples become lists)."""
    return dataclasses.asdict(cfg)


def _build(cls: type, data: dict[str, Any]) -> Any:
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        sub = {"unet": UNetConfig, "diffusion": DiffusionConfig, "inverse": InverseDynamicsConfig}
        if cls is PolicyConfig and f.name in sub:
            value = _build(sub[f.name], value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def policy_config_from_dict(data: dict[str, Any]) -> PolicyConfig:
    """Inverse of :func:`to_dict` for :class:`PolicyConfig` (unknown keys are ignored)."""
    return _build(PolicyConfig, data)


def train_config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """Inverse of :func:`to_dict` for :class:`TrainConfig` (unknown keys are ignored)."""
    return _build(TrainConfig, data)
