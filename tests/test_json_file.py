"""The one JSON-input reader: missing file and invalid JSON become named ConfigErrors."""

from __future__ import annotations

import pytest

from s2r.core.errors import ConfigError
from s2r.core.json_file import load_json


def test_load_json_reads_and_names_bad_input(tmp_path) -> None:
    good = tmp_path / "a.json"
    good.write_text('[[1, 2], [3.5, 4]]')
    assert load_json(good, "--actions") == [[1, 2], [3.5, 4]]
    with pytest.raises(ConfigError, match=r"^--actions .*missing\.json: file not found$"):
        load_json(tmp_path / "missing.json", "--actions")
    with pytest.raises(ConfigError, match=r": file not found$"):
        load_json(tmp_path, "--actions")  # a folder
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2")
    with pytest.raises(ConfigError, match=r"^--init-states .*bad\.json: not valid JSON \(.*line 1"):
        load_json(bad, "--init-states")
