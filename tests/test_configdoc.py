"""docs/configuration.md is generated from the config dataclasses and kept fresh."""

from __future__ import annotations

import dataclasses
import pathlib

from hzd_mjx import config_sections, configdoc
from hzd_mjx.config import Config, to_dict

PAGE = pathlib.Path(__file__).resolve().parents[1] / "docs" / "configuration.md"


def _keys(data: dict, prefix: str = "") -> list[str]:
    keys = []
    for name, value in data.items():
        keys += _keys(value, f"{prefix}{name}.") if isinstance(value, dict) else [f"{prefix}{name}"]
    return keys


def test_the_page_is_what_the_dataclasses_generate():
    assert configdoc.main(["--check", str(PAGE)]) == 0, "regenerate: python -m hzd_mjx.configdoc --out docs/configuration.md"


def test_every_key_has_a_row_and_a_meaning():
    page = configdoc.render()
    for key in _keys(to_dict(Config())):
        rows = [line for line in page.splitlines() if line.startswith(f"| `{key}` |")]
        assert len(rows) == 1, key
        assert rows[0].rstrip(" |").split(" | ")[-1].strip(), f"{key} has no comment in config_sections.py"


def test_a_stale_page_fails_the_check(tmp_path, capsys):
    stale = tmp_path / "configuration.md"
    stale.write_text(configdoc.render().replace("`env.physics_dt_s`", "`env.physics_dt`"))
    assert configdoc.main(["--check", str(stale)]) == 1
    assert "is stale: regenerate it with python -m hzd_mjx.configdoc --out" in capsys.readouterr().err


def test_field_docs_reads_trailing_and_preceding_comments():
    docs = configdoc.field_docs(config_sections.EnvConfig)
    assert docs["physics_dt_s"] == "paper: 2 kHz physics and PD"
    assert docs["command_time_jitter_s"].startswith("Each change after the first command")
    assert {f.name for f in dataclasses.fields(config_sections.EnvConfig)} == set(docs)
