"""`python -m hzd_mjx.configdoc`: docs/configuration.md, every config key, generated from the config dataclasses.

    python -m hzd_mjx.configdoc --out docs/configuration.md     # regenerate the page
    python -m hzd_mjx.configdoc --check docs/configuration.md   # exit 1 if the page is stale (tests do this)

The dataclasses of `hzd_mjx.config_sections` are the single source: each key's type and default come from the
field, its meaning from the field's comment (the comment at the end of its line, else the comment lines right
above it), its unit from the name's suffix (`_s`, `_m`, `_rad`, `_mps`, ...). The section's docstring heads
each table.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import pathlib
import sys
import tokenize
import typing

from hzd_mjx import config_sections
from hzd_mjx.config import Config

UNITS = (("_radps", "rad/s"), ("_mps", "m/s"), ("_rad", "rad"), ("_kg", "kg"), ("_N", "N"), ("_m", "m"), ("_s", "s"))
HEADER = """# Configuration

Every key of a config (a preset in `configs/`, a `KEY=VALUE` override, a run's `config.yaml`), with its type,
default and unit. Generated from the dataclasses in `src/hzd_mjx/config_sections.py` by
`python -m hzd_mjx.configdoc --out docs/configuration.md`; `tests/test_configdoc.py` fails when this page is
stale. A preset lists only what differs from these defaults, and may build on another with `extends: NAME`.
"""


def _comments(source: str) -> dict[int, str]:
    """Line number (1-based, in source) -> the text of the comment on that line."""
    found = {}
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            found[token.start[0]] = token.string.lstrip("#").strip()
    return found


def field_docs(cls: type) -> dict[str, str]:
    """{field name: its comment} for a dataclass of this package (see the module docstring); a field with no
    comment of its own that follows a comment block takes "See `previous`." in `_rows`."""
    return {name: text for name, (text, _) in _field_comments(cls).items()}


def _field_comments(cls: type) -> dict[str, tuple[str, bool]]:
    """{field name: (its comment, whether it came from the comment lines above the field)}."""
    source = inspect.getsource(cls)
    lines = source.splitlines()
    comments = _comments(source)
    docs = {}
    for node in ast.parse(source).body[0].body:
        if not isinstance(node, ast.AnnAssign) or not isinstance(node.target, ast.Name):
            continue
        text, block = comments.get(node.lineno), False
        if text is None:
            above, line = [], node.lineno - 1
            while line >= 1 and lines[line - 1].lstrip().startswith("#"):
                above.insert(0, comments[line])
                line -= 1
            text, block = " ".join(above), bool(above)
        docs[node.target.id] = (text, block)
    return docs


def unit(name: str) -> str:
    for suffix, text in UNITS:
        if name.endswith(suffix) or f"{suffix}_" in name:
            return text
    return ""


def _type_name(annotation: typing.Any) -> str:
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    return text.replace("typing.", "").replace("Range", "[low, high]").replace("tuple[StageConfig, ...]", "list of stages")


def _default(field: dataclasses.Field) -> str:
    if field.default is not dataclasses.MISSING:
        value = field.default
    elif field.default_factory is not dataclasses.MISSING:
        value = field.default_factory()
    else:
        return "(required)"
    if isinstance(value, tuple):
        value = [list(v) if isinstance(v, tuple) else v for v in value]
    text = repr(value).replace("'", '"')
    return f"`{text}`" if text != '""' else '`""`'


def _rows(cls: type, prefix: str) -> list[str]:
    docs = _field_comments(cls)
    rows, documented = [], None
    for field in dataclasses.fields(cls):
        key = f"{prefix}.{field.name}"
        if dataclasses.is_dataclass(field.default):
            rows += _rows(type(field.default), key)
            continue
        text, block = docs.get(field.name, ("", False))
        doc = " ".join(text.split())
        if doc:
            documented = key if block else None
        elif documented:  # one comment block above a group of fields
            doc = f"See `{documented}`."
        cells = (f"`{key}`", _type_name(field.type), _default(field), unit(field.name), doc)
        rows.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    return rows


def render() -> str:
    """The whole page."""
    parts = [HEADER]
    for section in dataclasses.fields(Config):
        cls = type(section.default)
        summary = " ".join((inspect.getdoc(cls) or "").split("\n\n")[0].split())
        parts += [f"\n## `{section.name}`\n", f"{summary}\n", "| key | type | default | unit | meaning |",
                  "| --- | --- | --- | --- | --- |", *_rows(cls, section.name)]
        if cls is config_sections.TrainConfig:
            parts.append("\nA stage (`train.stages` entry): `{name, until: {generation: N} | {mean_episode_s: X, "
                         "for_generations: K}, overrides: {KEY: VALUE}}`; the last stage may leave out `until`. "
                         f"A stage may not set {', '.join(f'`{k}`' for k in config_sections.STAGE_FIXED_KEYS)}.")
    return "\n".join(parts) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hzd_mjx.configdoc", description=__doc__.splitlines()[0],
                                     epilog="examples:\n  python -m hzd_mjx.configdoc --out docs/configuration.md\n"
                                            "  python -m hzd_mjx.configdoc --check docs/configuration.md",
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--out", help="write the page here (default: print it)")
    group.add_argument("--check", metavar="PAGE", help="exit 1 if PAGE differs from what would be generated")
    args = parser.parse_args(argv)
    page = render()
    if args.check:
        path = pathlib.Path(args.check)
        if not path.is_file() or path.read_text() != page:
            print(f"error: {path} is stale: regenerate it with python -m hzd_mjx.configdoc --out {path}", file=sys.stderr)
            return 1
        return 0
    if args.out:
        pathlib.Path(args.out).write_text(page)
    else:
        sys.stdout.write(page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
