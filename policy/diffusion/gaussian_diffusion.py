"""DDPM with epsilon prediction, learned-range variance and the hybrid loss; DDPM / DDIM /
DPM-Solver++(2M) sampling with inpainting of known entries.

Training (improved DDPM, Nichol & Dhariwal 2021): the network outputs eps and, with
``learn_sigma``, an interpolation value v in [-1, 1] per entry; the variance is
``exp(frac * log beta_t + (1 - frac) * log beta~_t)``, ``frac = (v + 1) / 2``.
L_hybrid = L_simple + lambda * T * L_t where L_t is the variational-bound term of the sampled
step (KL of the posterior to the model, in bits per entry; the decoder NLL at t = 0,
continuous or discretised: ``t0_term``). L_t
trains only the variance: it reuses the SAME network output with eps detached, so one
forward pass gives both terms.

Inpainting: entries where ``known_mask`` is True are set to their clean values in x_t at
training time (and excluded from the loss) and after every denoising step at sampling time,
so the observed states are kept exactly.
"""

from __future__ import annotations

import math
from typing import Callable

import torch

from policy.diffusion.config import SAMPLERS, DiffusionConfig
from policy.diffusion.schedule import NoiseSchedule, extract

ModelFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
LN2 = math.log(2.0)


def normal_kl(mean1: torch.Tensor, logvar1: torch.Tensor, mean2: torch.Tensor, logvar2: torch.Tensor) -> torch.Tensor:
    """KL(N(mean1, exp logvar1) || N(mean2, exp logvar2)) per entry, nats."""
    return 0.5 * (-1.0 + logvar2 - logvar1 + torch.exp(logvar1 - logvar2) + (mean1 - mean2) ** 2 * torch.exp(-logvar2))


def gaussian_nll(x: torch.Tensor, mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """-log N(x; mean, exp logvar) per entry, nats (continuous decoder for t = 0)."""
    return 0.5 * (math.log(2 * math.pi) + logvar + (x - mean) ** 2 * torch.exp(-logvar))


def discretized_gaussian_nll(x: torch.Tensor, mean: torch.Tensor, logvar: torch.Tensor, bin_width: float) -> torch.Tensor:
    """-log P(bin of x) per entry, nats, under N(mean, exp logvar) (improved DDPM's decoder).

    The bin is ``[x - w/2, x + w/2]`` for data normalised to [-1, 1], ``w = bin_width``;
    a bin reaching past -1 (or +1) is open to -inf (+inf), so the edge values carry the
    tail mass. P is a probability, so the NLL is >= 0; P is floored at 1e-12 (NLL at most
    27.6 nats, improved DDPM's floor: below it float32 cannot resolve the difference of the
    two CDFs, and the gradient of a far-off bin would be unbounded).
    """
    if not (math.isfinite(bin_width) and 0.0 < bin_width <= 2.0):
        raise ValueError(f"discretized_gaussian_nll: bin_width = {bin_width} must be in (0, 2]")
    half = 0.5 * bin_width
    inv_std = torch.exp(-0.5 * logvar)
    upper = (x + half - mean) * inv_std
    lower = (x - half - mean) * inv_std
    log_cdf_upper = torch.special.log_ndtr(upper)  # log P(X <= x + w/2)
    log_sf_lower = torch.special.log_ndtr(-lower)  # log P(X >= x - w/2)
    # centre bins: log(Phi(b) - Phi(a)) = log Phi(b) + log(1 - exp(log Phi(a) - log Phi(b))),
    # in log space (float32 Phi underflows past 5.9 sigma) and on the side of the mean where
    # the CDFs are small (right of it: the mirrored bin, Phi(-a) - Phi(-b))
    right = (lower + upper) > 0
    a = torch.where(right, -upper, lower)
    b = torch.where(right, -lower, upper)
    log_b = torch.special.log_ndtr(b)
    log_mid = log_b + torch.log((-torch.expm1(torch.special.log_ndtr(a) - log_b)).clamp_min(1e-30))
    log_p = torch.where(x - half <= -1.0, log_cdf_upper, torch.where(x + half >= 1.0, log_sf_lower, log_mid))
    return -log_p.clamp(min=math.log(1e-12), max=0.0)


def _masked_mean(x: torch.Tensor, mask: torch.Tensor | None, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over all but the batch axis, only where ``mask`` (broadcastable) is True;
    ``weights`` (C,) weigh the last axis (a weighted mean: the weights' scale cancels)."""
    if mask is None and weights is None:
        return x.flatten(1).mean(dim=1)
    m = torch.ones_like(x) if mask is None else mask.to(x.dtype).expand_as(x)
    if weights is not None:
        m = m * weights.to(x.dtype)
    return (x * m).flatten(1).sum(dim=1) / m.flatten(1).sum(dim=1).clamp_min(1e-12)


class GaussianDiffusion:
    """The forward process, the losses and the samplers for one :class:`DiffusionConfig`."""

    def __init__(self, cfg: DiffusionConfig) -> None:
        self.cfg = cfg
        self.schedule = NoiseSchedule.make(cfg.beta_schedule, cfg.num_train_timesteps)

    @property
    def num_timesteps(self) -> int:
        return self.schedule.num_steps

    @property
    def output_multiplier(self) -> int:
        """Network output channels per data channel (2 with learned variance)."""
        return 2 if self.cfg.learn_sigma else 1

    # ---- forward process ------------------------------------------------------------
    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        s = self.schedule
        return extract(s.sqrt_ac, t, x0.ndim) * x0 + extract(s.sqrt_one_minus_ac, t, x0.ndim) * noise

    def q_posterior(self, x0: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.schedule
        mean = extract(s.posterior_mean_coef1, t, x0.ndim) * x0 + extract(s.posterior_mean_coef2, t, x0.ndim) * x_t
        return mean, extract(s.posterior_log_variance, t, x0.ndim).expand_as(x0)

    # ---- model distribution ---------------------------------------------------------
    def split(self, out: torch.Tensor, channels: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Network output (..., m * C) -> eps (..., C), v (..., C) or None."""
        if self.cfg.learn_sigma:
            return out[..., :channels], out[..., channels:]
        return out, None

    def predict_x0(self, sched: NoiseSchedule, out: torch.Tensor, x_t: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """x_0 from the network's mean output under the configured ``prediction_type``."""
        nd = x_t.ndim
        kind = self.cfg.prediction_type
        if kind == "epsilon":
            return extract(sched.sqrt_recip_ac, k, nd) * x_t - extract(sched.sqrt_recipm1_ac, k, nd) * out
        if kind == "sample":
            return out
        if kind == "v":
            return extract(sched.sqrt_ac, k, nd) * x_t - extract(sched.sqrt_one_minus_ac, k, nd) * out
        from s2r.core.errors import ConfigError

        raise ConfigError(f"prediction_type {kind!r}: expected 'epsilon', 'sample' or 'v'")

    def target(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Regression target of the mean output: eps, x_0 or v = sqrt(ab) eps - sqrt(1 - ab) x_0.

        ``noise`` is the clean eps: with input perturbation the target stays the one of the
        unperturbed x_t (see :attr:`DiffusionConfig.input_perturbation`)."""
        kind = self.cfg.prediction_type
        if kind == "epsilon":
            return noise
        if kind == "sample":
            return x0
        s = self.schedule
        return extract(s.sqrt_ac, t, x0.ndim) * noise - extract(s.sqrt_one_minus_ac, t, x0.ndim) * x0

    def p_mean_variance(
        self, sched: NoiseSchedule, eps: torch.Tensor, v: torch.Tensor | None, x_t: torch.Tensor, k: torch.Tensor, clip: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mean, log-variance of p(x_{k-1} | x_k) and the predicted x_0, on schedule ``sched``
        (``eps`` is the network's mean output, whatever its ``prediction_type``)."""
        nd = x_t.ndim
        x0 = self.predict_x0(sched, eps, x_t, k)
        if clip:
            x0 = x0.clamp(-1.0, 1.0)
        mean = extract(sched.posterior_mean_coef1, k, nd) * x0 + extract(sched.posterior_mean_coef2, k, nd) * x_t
        min_log = extract(sched.posterior_log_variance, k, nd)
        if v is None:
            logvar = min_log.expand_as(x_t)
        else:
            frac = (v + 1.0) / 2.0
            logvar = frac * extract(sched.log_betas, k, nd) + (1.0 - frac) * min_log
        return mean, logvar, x0

    # ---- training -------------------------------------------------------------------
    def decoder_nll(self, x0: torch.Tensor, mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """-log p(x_0 | x_1) per entry, nats, by ``cfg.t0_term`` (``"gaussian"``: the
        continuous density, may be negative; ``"discretized"``: a bin probability, >= 0)."""
        if self.cfg.t0_term == "discretized":
            return discretized_gaussian_nll(x0, mean, logvar, self.cfg.t0_bin_width)
        if self.cfg.t0_term == "gaussian":
            return gaussian_nll(x0, mean, logvar)
        from s2r.core.errors import ConfigError

        raise ConfigError(f"t0_term {self.cfg.t0_term!r}: expected 'gaussian' or 'discretized'")

    def training_losses(
        self,
        model_fn: ModelFn,
        x0: torch.Tensor,
        t: torch.Tensor,
        noise: torch.Tensor,
        known_mask: torch.Tensor | None = None,
        entry_weights: torch.Tensor | None = None,
        perturbation: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Per-sample losses (B,): ``loss`` (hybrid), ``mse`` (of the ``prediction_type``
        target: eps by default) and ``vb`` (bits per entry).

        Args:
            model_fn: (x_t, t) -> network output (B, T, m * C).
            x0: clean normalised data (B, T, C).
            t: training timesteps (B,).
            noise: N(0, I) like ``x0``.
            known_mask: (B or 1, T, C or 1) True where x0 is observed (inpainted, not scored).
            entry_weights: (C,) weights of the entries in ``mse`` (a weighted mean over
                entries and steps); None = all equal. ``vb`` stays unweighted.
            perturbation: xi ~ N(0, I) like ``x0`` for input perturbation; used only when
                ``cfg.input_perturbation`` > 0 (then required): x_t is built from
                ``noise + input_perturbation * xi``, the target from ``noise`` alone.
        """
        gamma = self.cfg.input_perturbation
        if gamma > 0:
            if perturbation is None:
                raise ValueError("training_losses: input_perturbation > 0 needs the perturbation tensor xi")
            x_t = self.q_sample(x0, t, noise + gamma * perturbation)
        else:
            x_t = self.q_sample(x0, t, noise)
        if known_mask is not None:
            x_t = torch.where(known_mask, x0, x_t)
        score_mask = None if known_mask is None else ~known_mask
        out = model_fn(x_t, t)
        eps, v = self.split(out, x0.shape[-1])
        mse = _masked_mean((eps - self.target(x0, noise, t)) ** 2, score_mask, entry_weights)
        terms = {"mse": mse}
        if v is not None:
            # the variational term trains only the variance: same output, eps frozen
            mean_q, logvar_q = self.q_posterior(x0, x_t, t)
            mean_p, logvar_p, _ = self.p_mean_variance(self.schedule, eps.detach(), v, x_t, t, clip=False)
            kl = normal_kl(mean_q, logvar_q, mean_p, logvar_p) / LN2
            nll = self.decoder_nll(x0, mean_p, logvar_p) / LN2
            first = (t == 0).reshape(-1, *([1] * (x0.ndim - 1)))
            vb = _masked_mean(torch.where(first, nll, kl), score_mask)
            terms["vb"] = vb
            terms["loss"] = mse + self.cfg.vlb_weight * self.num_timesteps * vb
        else:
            terms["vb"] = torch.zeros_like(mse)
            terms["loss"] = mse
        return terms

    # ---- sampling -------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self,
        model_fn: ModelFn,
        shape: tuple[int, ...],
        generator: torch.Generator | None = None,
        known_values: torch.Tensor | None = None,
        known_mask: torch.Tensor | None = None,
        sampler: str | None = None,
        num_steps: int | None = None,
        temperature: float | None = None,
        cut_after: int = 0,
        cut: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Draw x_0 (shape) with DDPM, DDIM or DPM-Solver++(2M) on a respaced schedule.

        ``"dpmpp2m"`` is the deterministic multistep DPM-Solver++ of Lu et al. 2022
        ("DPM-Solver++: Fast Solver for Guided Sampling of Diffusion Probabilistic
        Models", Algorithm 2): the same probability-flow ODE as DDIM with eta = 0, solved in
        log-SNR with a second-order correction from the previous step's predicted x_0, so on a
        smooth ODE fewer network passes reach the accuracy of more DDIM steps (on the shipped
        policy's plans they do not: ``benchmarks/sampler_agreement.py``). Its first step and its
        last (onto t = 0, where the step in log-SNR is infinite) are first order, that is
        DDIM's; with one or two steps it is DDIM.

        ``known_values`` / ``known_mask`` (broadcastable to ``shape``): entries kept fixed
        (inpainted after every step, so they come back exactly). Defaults come from the config.

        ``cut``: after ``cut_after`` denoising steps (>= 1, and before the last), ``cut`` gets
        that step's predicted x_0 (B, ...) and returns the rows (long, (B',)) that go on; the
        later steps run on those rows only (``model_fn`` must then expect them: the caller
        narrows its own condition), and the result has B' rows.
        """
        cfg = self.cfg
        sampler = sampler or cfg.sampler
        if sampler not in SAMPLERS:
            from s2r.core.errors import ConfigError

            raise ConfigError(f"sampler {sampler!r}: expected one of {', '.join(SAMPLERS)}")
        sched = self.schedule.respaced(num_steps or cfg.num_inference_steps)
        temp = cfg.init_noise_temperature if temperature is None else temperature
        x = temp * torch.randn(shape, generator=generator)

        def inpaint(z: torch.Tensor) -> torch.Tensor:
            if known_mask is None:
                return z
            return torch.where(known_mask, known_values.expand_as(z), z)

        x = inpaint(x)
        B, nd = shape[0], len(shape)
        x0_prev: torch.Tensor | None = None  # dpmpp2m: the previous step's predicted x_0
        for k in reversed(range(sched.num_steps)):
            kt = torch.full((B,), k, dtype=torch.long)
            out = model_fn(x, sched.model_timesteps[kt])
            eps, v = self.split(out, shape[-1])
            mean, logvar, x0 = self.p_mean_variance(sched, eps, v, x, kt, cfg.clip_sample)
            if cut is not None and k > 0 and sched.num_steps - k == cut_after:
                rows = cut(x0)
                x, x0, mean, logvar, kt = x[rows], x0[rows], mean[rows], logvar[rows], kt[rows]
                if x0_prev is not None:
                    x0_prev = x0_prev[rows]
                if known_values is not None and known_values.shape[0] == B:
                    known_values = known_values[rows]
                B = len(rows)
                shape = (B, *shape[1:])
            if sampler == "ddpm":
                if k > 0:
                    x = mean + torch.exp(0.5 * logvar) * torch.randn(shape, generator=generator)
                else:
                    x = mean
            elif sampler == "dpmpp2m":
                x = self._dpmpp2m_step(sched, x, x0, x0_prev, k)
                x0_prev = x0
            else:
                ab = extract(sched.alphas_cumprod, kt, nd)
                ab_prev = extract(sched.alphas_cumprod_prev, kt, nd)
                eps = (extract(sched.sqrt_recip_ac, kt, nd) * x - x0) / extract(sched.sqrt_recipm1_ac, kt, nd)
                sigma = cfg.ddim_eta * torch.sqrt((1 - ab_prev) / (1 - ab) * (1 - ab / ab_prev))
                x = ab_prev.sqrt() * x0 + torch.sqrt((1 - ab_prev - sigma**2).clamp_min(0.0)) * eps
                if cfg.ddim_eta > 0 and k > 0:
                    x = x + sigma * torch.randn(shape, generator=generator)
            x = inpaint(x)
        return x

    @staticmethod
    def _dpmpp2m_step(
        sched: NoiseSchedule, x: torch.Tensor, x0: torch.Tensor, x0_prev: torch.Tensor | None, k: int
    ) -> torch.Tensor:
        """One DPM-Solver++(2M) step of ``sched`` from step k to k - 1 (k = 0: onto the data).

        With alpha = sqrt(ab), sigma = sqrt(1 - ab), lambda = log(alpha / sigma) and
        h = lambda_{k-1} - lambda_k: x_{k-1} = (sigma_{k-1} / sigma_k) x_k
        - alpha_{k-1} (e^{-h} - 1) D, where D = x0 on the first step, and otherwise
        D = (1 + 1 / (2 r)) x0 - 1 / (2 r) x0_prev with r = h_prev / h. The step onto
        t = 0 (ab_prev = 1, sigma = 0) returns x0 itself, as DDIM's does.
        """
        ac = sched.alphas_cumprod_np
        if k == 0:
            return x0

        def lam(i: int) -> float:
            return 0.5 * math.log(ac[i] / (1.0 - ac[i]))

        a_next, s_next, s_cur = math.sqrt(ac[k - 1]), math.sqrt(1.0 - ac[k - 1]), math.sqrt(1.0 - ac[k])
        h = lam(k - 1) - lam(k)
        d = x0
        if x0_prev is not None and k + 1 < sched.num_steps:
            r = (lam(k) - lam(k + 1)) / h
            d = (1.0 + 0.5 / r) * x0 - (0.5 / r) * x0_prev
        return (s_next / s_cur) * x - a_next * math.expm1(-h) * d
