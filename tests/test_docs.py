"""The reference's tables are the code's: every command and flag (the argparse parsers), every
configuration key and its default (config.py's dataclasses), the flight log's columns and the exit
codes, as scripts/gen_reference.py generates them now, equal what docs/reference/ holds. When a
flag, a key or a column changes, run the script and commit the pages it rewrites."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIX = "run `python scripts/gen_reference.py` and commit the pages it rewrites"


def _gen():
    spec = importlib.util.spec_from_file_location("gen_reference", ROOT / "scripts" / "gen_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


GEN = _gen()


@pytest.mark.parametrize("name", sorted(GEN.SECTIONS))
def test_the_committed_table_is_what_the_code_generates(name):
    path = GEN.SECTIONS[name][0]
    have = GEN.committed(name)
    assert have is not None, f"{path} lost its generated section '{name}' (its marker lines); {FIX}"
    want = GEN.generate(name)
    if have != want:
        old, new = set(have.splitlines()), set(want.splitlines())
        gone = [ln for ln in have.splitlines() if ln not in new][:5]
        added = [ln for ln in want.splitlines() if ln not in old][:5]
        pytest.fail(f"{path}: the '{name}' table differs from the code; {FIX}.\n"
                    f"  in the page, not in the code: {gone}\n  in the code, not in the page: {added}")


@pytest.mark.parametrize("name", sorted(GEN.SECTIONS))
def test_every_generated_row_says_what_it_is(name):
    # A new key or column without a meaning shows as the placeholder: give it one.
    rows = [ln for ln in GEN.generate(name).splitlines() if GEN.UNDESCRIBED in ln]
    assert not rows, f"rows without a meaning: {rows}; add it to scripts/gen_reference.py (KEY_MEANINGS, " \
                     f"COLUMN_MEANINGS, MISSION_MEANINGS, EXIT_MEANINGS) or a comment beside the field"


def test_the_tables_cover_the_code():
    from clover_stsmc.cli import build_parser
    from clover_stsmc.config import Config
    from clover_stsmc.node.log import COLUMNS

    commands = GEN.generate("commands")
    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    for name, parser in sub.choices.items():
        assert f"## `clover-stsmc {name}`" in commands, name
        for action in parser._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help") and action.help != "==SUPPRESS==":
                    assert f"`{flag}`" in commands, (name, flag)
    config = GEN.generate("configuration")
    for section in ("control", "node", "vision"):
        sec = getattr(Config(), section)
        for key in sec.__dataclass_fields__:
            nested = hasattr(getattr(sec, key), "__dataclass_fields__")
            assert (f"### `{section}.{key}`" if nested else f"| `{key}` |") in config, (section, key)
    log = GEN.generate("log-columns")
    assert all(f"`{c}`" in log for c in COLUMNS)
    assert [ln.split("|")[1].strip() for ln in GEN.generate("exit-codes").splitlines()[2:]] == \
        ["0", "1", "2", "3", "4", "5", "130"]


def test_the_check_sees_a_stale_page(tmp_path):
    # The comparison must be able to fail: a page whose table lost a row.
    path, _ = GEN.SECTIONS["configuration"]
    page = tmp_path / path
    page.parent.mkdir(parents=True)
    begin, end = GEN._markers("configuration")
    page.write_text(f"# C\n\n{begin}\n{GEN.generate('configuration')}{end}\n")
    assert GEN.committed("configuration", tmp_path) == GEN.generate("configuration")
    page.write_text(page.read_text().replace("| `rate_hz` |", "| `rate` |"))
    assert GEN.committed("configuration", tmp_path) != GEN.generate("configuration")
    GEN.write("configuration", tmp_path)
    assert GEN.committed("configuration", tmp_path) == GEN.generate("configuration")
