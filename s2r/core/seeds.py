"""The seed range every command accepts: numpy's ``RandomState`` takes seeds in [0, 2^32 - 1]
(the Push-L reset distribution, SPEC section 3, draws from ``RandomState(seed)``)."""

#: Largest seed (inclusive).
SEED_MAX = 2**32 - 1
