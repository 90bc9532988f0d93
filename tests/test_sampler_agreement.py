"""benchmarks/sampler_agreement.py: samplers' executed targets against a many-step reference."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.append(str(ROOT / "benchmarks"))

import sampler_agreement as sa  # noqa: E402


def test_the_reference_agrees_with_itself_and_the_rows_follow_the_baseline(capsys):
    assert sa.main(["--rows", "dpmpp2m:6,ddim:4,dpmpp2m:4", "--reference", "dpmpp2m:6", "--windows", "3", "--every",
                    "40", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["windows"] == 3 and out["candidates"] == 8
    rows = out["rows"]
    assert [(r["sampler"], r["steps"], r["baseline"]) for r in rows] == [
        ("dpmpp2m", 6, True), ("ddim", 4, False), ("dpmpp2m", 4, False)]  # the shipped sampling listed once
    assert rows[0]["first_median"] == 0.0 and rows[0]["within_1_unit"] == 1.0  # same sampler, same noise
    assert rows[1]["all_mean"] > 0.0 and rows[2]["all_mean"] > 0.0


def test_rows_are_parsed_and_bad_arguments_are_one_line_errors(capsys):
    samplers = ("ddim", "ddpm", "dpmpp2m")
    assert sa.parse_rows("ddim:8, dpmpp2m:6", samplers) == [("ddim", 8), ("dpmpp2m", 6)]
    for bad in ("ddim", "ddim:0", "heun:4", "ddim:x", ""):
        assert sa.parse_rows(bad, samplers) is None
    for argv in (["--rows", "ddim"], ["--reference", "ddim:8,ddim:4"], ["--windows", "0"], ["--every", "0"],
                 ["--checkpoint", "nope.pt"], ["--checkpoint", str(ROOT / "fixtures/policy/dp.pt")]):
        assert sa.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("sampler_agreement: error:") and err.count("\n") == 1
