"""benchmarks/policy.py: its sampler labels, the generated table spliced between markers (the
prose around it kept), and per-row results merged so two runs can share one file."""

from __future__ import annotations

import json

import pytest

from policy.diffusion.config import DiffusionConfig

from benchmark_module import load_benchmark  # noqa: E402  (tests folder is on sys.path under pytest)



@pytest.fixture(scope="module")
def bench():
    return load_benchmark("policy", "policy_benchmark")


def test_the_policy_benchmark_labels_the_sampling_it_ran(bench):
    """The sampler column names the candidates and their temperature, so a row of the shipped
    best-of-8 checkpoint is not read as one plan."""
    assert bench._sampler_label(DiffusionConfig()) == "ddim x8"
    assert bench._sampler_label(DiffusionConfig(num_candidates=8, init_noise_temperature=1.0)) == \
        "ddim x8, best of 8 at temperature 1"
    assert bench._sampler_label(DiffusionConfig(sampler="ddpm", num_inference_steps=20, num_candidates=2,
                                                init_noise_temperature=0.75)) == "ddpm x20, best of 2 at temperature 0.75"


def test_the_table_is_spliced_between_the_markers_and_the_prose_kept(bench, tmp_path):
    md = tmp_path / "policy.md"
    md.write_text(f"intro\n{bench.BEGIN_MARK}\nold table\n{bench.END_MARK}\n\nprose after\n")
    assert bench.splice_generated(md, "| new | table |\n") == \
        f"intro\n{bench.BEGIN_MARK}\n| new | table |\n{bench.END_MARK}\n\nprose after\n"
    assert bench.splice_generated(tmp_path / "new.md", "t") == f"{bench.BEGIN_MARK}\nt\n{bench.END_MARK}\n"


@pytest.mark.parametrize("text", ["hand-written prose only\n", "{end}\nx\n{begin}\n", "{begin}\n{begin}\n{end}\n"])
def test_a_file_without_one_ordered_pair_of_markers_is_refused(bench, tmp_path, text):
    md = tmp_path / "policy.md"
    md.write_text(text.format(begin=bench.BEGIN_MARK, end=bench.END_MARK))
    with pytest.raises(ValueError, match="policy.md: expected one line"):
        bench.splice_generated(md, "t")


def test_the_command_refuses_a_markdown_file_without_markers_before_any_rollout(bench, tmp_path, capsys):
    md = tmp_path / "notes.md"
    md.write_text("keep me\n")
    assert bench.main(["--rows", "ours", "--md", str(md), "--results", str(tmp_path / "r.json")]) == 2
    assert "notes.md: expected one line" in capsys.readouterr().err
    assert md.read_text() == "keep me\n"
    assert not (tmp_path / "r.json").exists()


def test_a_row_is_merged_into_the_results_other_runs_wrote_meanwhile(bench, tmp_path):
    res = tmp_path / "policy.json"
    res.write_text(json.dumps({"dp": {"success_rate": 0.16}}))
    merged = bench.merge_result(res, "ours", {"success_rate": 0.54})
    assert merged == json.loads(res.read_text()) == {"dp": {"success_rate": 0.16}, "ours": {"success_rate": 0.54}}


@pytest.mark.parametrize("text, expected", [("{not json", "not JSON"), ("[1, 2]", "expected a JSON object")])
def test_an_unreadable_results_file_is_refused_before_any_rollout(bench, tmp_path, capsys, text, expected):
    res = tmp_path / "r.json"
    res.write_text(text)
    md = tmp_path / "new.md"
    assert bench.main(["--rows", "ours", "--md", str(md), "--results", str(res)]) == 2
    err = capsys.readouterr().err
    assert "r.json: " in err and expected in err
    assert res.read_text() == text and not md.exists()


def test_each_protocol_has_its_own_table_in_one_file(bench, tmp_path):
    """``--protocol shipped`` splices between its own markers and leaves the other table as it is."""
    paper, shipped = bench.markers("paper"), bench.markers("shipped")
    assert paper[0] != shipped[0] and "(shipped)" in shipped[0] and bench.markers() == (bench.BEGIN_MARK, bench.END_MARK)
    md = tmp_path / "policy.md"
    md.write_text(f"{paper[0]}\npaper table\n{paper[1]}\nprose\n{shipped[0]}\nold\n{shipped[1]}\n")
    assert bench.splice_generated(md, "new", "shipped") == \
        f"{paper[0]}\npaper table\n{paper[1]}\nprose\n{shipped[0]}\nnew\n{shipped[1]}\n"
    with pytest.raises(ValueError, match="generated table \\(dp-only\\), begin"):
        bench.splice_generated(md, "t", "dp-only")


@pytest.mark.parametrize("name", ["Shipped", "a b", "", "x" * 40])
def test_a_bad_protocol_name_is_refused_before_any_rollout(bench, tmp_path, capsys, name):
    md = tmp_path / "new.md"
    assert bench.main(["--rows", "ours", "--protocol", name, "--md", str(md), "--results", str(tmp_path / "r.json")]) == 2
    assert "--protocol" in capsys.readouterr().err and not md.exists()
