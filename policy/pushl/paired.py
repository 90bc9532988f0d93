"""Paired comparison of two policies' episodes on the same starts: the exact McNemar test.

Two policies run on the same seeds (or starts) differ only where one succeeds and the other
fails; the exact test asks whether those discordant episodes split more unevenly than a fair
coin would (two-sided binomial test on them). ``benchmarks/policy_levers.md`` reports
every screen this way: both / new only / old only, p.
"""

from __future__ import annotations

from typing import Any, Sequence


def paired_successes(first: Sequence[bool], second: Sequence[bool]) -> dict[str, Any]:
    """Success flags of the same episodes under two policies -> ``both``, ``first_only``,
    ``second_only`` (counts) and ``p`` (two-sided exact McNemar; 1.0 with no discordant
    episode). Raises ValueError if the two lists differ in length or are empty."""
    from scipy.stats import binomtest

    if len(first) != len(second) or not len(first):
        raise ValueError(f"paired_successes: {len(first)} and {len(second)} episodes; expected the same, >= 1")
    a, b = [bool(x) for x in first], [bool(x) for x in second]
    fo = sum(x and not y for x, y in zip(a, b))
    so = sum(y and not x for x, y in zip(a, b))
    p = float(binomtest(fo, fo + so, 0.5).pvalue) if fo + so else 1.0
    return {"both": sum(x and y for x, y in zip(a, b)), "first_only": fo, "second_only": so, "p": p}
