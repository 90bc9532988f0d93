"""The seed range every command accepts: numpy's ``RandomState`` takes seeds in [0, 2^32 - 1]
(the Push-L reset distribution, SPEC section 3, draws from ``RandomState(seed)``)."""

#: Largest seed (inclusive).
SEED_MAX = 2**32 - 1


def parse_seeds(text: str) -> list[int]:
    """``"A-B"`` (inclusive, A <= B, fewer than 10^7 seeds) or ``"A,B,C"`` -> the seeds.

    Raises:
        ValueError: any other text, or a seed outside [0, SEED_MAX]; the message says what
            was expected.
    """
    try:
        if "-" in text.strip().lstrip("-"):
            a, b = text.split("-", 1)
            lo, hi = int(a), int(b)
            if hi < lo or hi - lo >= 10_000_000:
                raise ValueError
            seeds = list(range(lo, hi + 1))
        else:
            seeds = [int(s) for s in text.split(",") if s.strip()]
        if not seeds or min(seeds) < 0 or max(seeds) > SEED_MAX:
            raise ValueError
        return seeds
    except ValueError:
        raise ValueError(
            f"expected A-B (inclusive, A <= B) or a non-empty comma list of seeds in [0, {SEED_MAX}], got {text!r}"
        ) from None
