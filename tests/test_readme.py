"""The README is the door: its Quick start is the contract (its test command is the one CI runs),
it stays short, and every page of docs/ is reachable from it through links that resolve. The pages
behind it stay usable: every `clover-stsmc` command of the tutorial and the how-tos parses with the
real command line, the dry runs they call runnable are, the how-tos stay short, and the user pages
say how things are, not how they came to be (history goes to docs/notes/). The reference tables'
match with the code is tests/test_docs.py's."""

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
NOTES = DOCS / "notes"

# A markdown link or image: [text](target) / ![alt](target); the target up to a space or ')'.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")

HOWTO_MAX_BYTES = 12_000
# How-to pages outside docs/howto/ (kept where a test of its own reads them).
HOWTOS_ELSEWHERE = [DOCS / "campaigns.md"]
# Phrases of a lab notebook, not of a user page: where the code stands now is all a user needs.
HISTORY_PHRASES = ("the session after", "this session", "before the last pass", "the last pass", "the old node",
                   "the previous revision", "shipped until", "the law before", "before issue", "issue's",
                   "in this pass", "a later pass", "the code before")
ISSUE = re.compile(r"issue [0-9]+", re.I)

# Words a how-to writes where the reader puts their own (a file, a port): fine in a command that
# shows a pattern, never in a dry run marked runnable. Each parses as a plain string, or as the
# value given here where the flag wants a number.
PLACEHOLDERS = {"FLIGHT.ulg": None, "FLIGHT.ulg.xz": None, "FLIGHT.csv": None, "flight-logs/FLIGHT.csv": None,
                "FILE": None, "FILE.yaml": None, "DIR": None, "HOST:PORT": None, "ADDR": None,
                "N": "1", "PORT": "14600"}
DRY_RUN_MARK = "<!-- dry-run -->"
FENCE = r"^[ \t]*```.*?^[ \t]*```"  # a fenced code block, indented in a list or not


def _prose(text: str) -> str:
    # Links inside code blocks and code spans are examples, not links.
    text = re.sub(FENCE, "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def _slug(heading: str) -> str:
    # GitHub's anchor for a heading: lower case, punctuation dropped (hyphens kept), spaces -> hyphens.
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(FENCE, "", path.read_text(), flags=re.S | re.M)
    slugs, seen = set(), {}
    for h in re.findall(r"^#{1,6} (.+)$", text, re.M):
        s = _slug(h)
        n = seen.get(s, 0)
        seen[s] = n + 1
        slugs.add(s if n == 0 else f"{s}-{n}")
    return slugs


def _relative_links(path: Path) -> list[str]:
    return [t for t in LINK.findall(_prose(path.read_text())) if not re.match(r"^[a-z][a-z0-9+.-]*:", t, re.I)]


def _pages() -> list[Path]:
    return sorted(DOCS.rglob("*.md"))


def _user_pages() -> list[Path]:
    return [README] + [p for p in _pages() if NOTES not in p.parents]


def _howtos() -> list[Path]:
    return sorted((DOCS / "howto").glob("*.md")) + [p for p in HOWTOS_ELSEWHERE if p.exists()]


def _resolve(src: Path, target: str) -> Path:
    file_part = target.partition("#")[0]
    return (src.parent / file_part).resolve() if file_part else src.resolve()


# --------------------------------------------------------------------------------------------- the door
def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    cmd = re.search(r'^TEST_COMMAND="(.*)"$', ci, re.M).group(1)
    readme = README.read_text()
    quick = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```(?:sh|bash)?\n(.*?)```", quick, re.S)
    commands = [line for b in blocks for line in b.strip().splitlines() if line and not line.startswith("#")]
    assert len(commands) == 2, commands
    assert commands[0].endswith("clover-stsmc fly --sitl --pose aruco --paper-disturbance --out flight-out"), commands[0]
    assert commands[1] == cmd


def test_readme_is_a_door_under_200_lines():
    n = len(README.read_text().splitlines())
    assert n < 200, f"README.md has {n} lines; move the detail to a page in docs/ and link it"


def test_the_quick_start_states_its_figures_once_marked_as_the_commands():
    quick = README.read_text().split("## Quick start", 1)[1].split("\n## ", 1)[0]
    mark = "<!-- figures: filled from the Quick start run -->"
    assert quick.count(mark) == 1, "the Quick start's figures sentence lost its marker"
    sentence = quick.split(mark, 1)[1].strip().splitlines()[0]
    assert re.search(r"RMS [0-9.]+ cm", sentence) and "real time" in sentence, sentence


def test_the_readme_shows_a_small_png_figure():
    # The door shows one flight; a figure of megabytes would make every clone pay for it.
    images = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", README.read_text())
    assert images, "the README shows no figure"
    for t in images:
        img = README.parent / t
        assert img.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and img.stat().st_size < 150_000, (t, img.stat().st_size)


# --------------------------------------------------------------------------------------------- links
def test_every_docs_page_is_reachable_from_the_readme():
    seen, todo = {README.resolve()}, [README]
    while todo:
        src = todo.pop()
        for t in _relative_links(src):
            dest = _resolve(src, t)
            if dest.suffix == ".md" and dest.exists() and dest not in seen:
                seen.add(dest)
                todo.append(dest)
    pages = _pages()
    assert len(pages) >= 20, [str(p.relative_to(ROOT)) for p in pages]
    orphans = [str(p.relative_to(ROOT)) for p in pages if p.resolve() not in seen]
    assert not orphans, f"pages no link from README.md leads to: {orphans}; link each from the README's index"


def test_every_relative_link_resolves():
    broken = []
    for src in [README, *_pages()]:
        for target in _relative_links(src):
            file_part, _, anchor = target.partition("#")
            dest = _resolve(src, target)
            if not dest.exists():
                broken.append(f"{src.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"{src.relative_to(ROOT)}: {target} (no such heading)")
    assert not broken, "\n".join(broken)


def test_every_image_in_docs_is_shown_by_a_page():
    # Figures move with their pages; one no page shows is a figure lost on the way.
    shown = {_resolve(src, t) for src in [README, *_pages()] for t in _relative_links(src)}
    images = [p for ext in ("png", "jpg", "svg") for p in DOCS.rglob(f"*.{ext}")]
    unused = [str(p.relative_to(ROOT)) for p in images if p.resolve() not in shown]
    assert not unused, f"images no page shows: {unused}"


def test_the_link_checker_sees_a_broken_link(tmp_path):
    # The checks above must be able to fail: a page with a dead file link and a dead anchor.
    page = tmp_path / "p.md"
    page.write_text("# P\n\n## A `b` c\n\nsee [x](nowhere.md), [y](#a-b-c), [z](#gone), `[no](code.md)`\n")
    targets = _relative_links(page)
    assert targets == ["nowhere.md", "#a-b-c", "#gone"]
    assert "a-b-c" in _anchors(page) and "gone" not in _anchors(page)


# --------------------------------------------------------------------------------------------- commands
def _code_blocks(text: str):
    """(language, body, marked as a dry run) of each fenced block."""
    for m in re.finditer(r"^[ \t]*```(\w*)\n(.*?)^[ \t]*```", text, re.S | re.M):
        before = text[:m.start()].rstrip().splitlines()
        yield m.group(1), m.group(2), bool(before) and before[-1].strip() == DRY_RUN_MARK


def _commands_in(text: str) -> list[tuple[str, bool]]:
    """Every `clover-stsmc ...` command of a page, and whether it sits in a block marked as a dry run."""
    out = []
    for lang, body, dry in _code_blocks(text):
        if lang not in ("", "sh", "bash", "text", "console"):
            continue
        body = re.sub(r"\\\n\s*", " ", body)  # continuation lines
        for line in body.splitlines():
            line = line.strip()
            if lang in ("text", "console"):
                if not line.startswith("$ "):
                    continue
                line = line[2:]
            line = re.sub(r"\s+#.*$", "", line)  # a comment after the command
            for part in re.split(r"&&|;|\|\|", line):
                part = part.strip()
                if part.startswith("clover-stsmc ") or part == "clover-stsmc":
                    out.append((part, dry))
    for span in re.findall(r"`([^`\n]+)`", re.sub(FENCE, "", text, flags=re.S | re.M)):
        # A command's bare name (`clover-stsmc design`) names it; one with arguments is a command.
        if span.startswith("clover-stsmc ") and len(span.split()) > 2 and "…" not in span and "..." not in span:
            out.append((span, False))
    return out


def _parse(command: str):
    """parse_args the command's argv with the real parsers (no --help: nothing runs); the error
    argparse would print, or None."""
    import contextlib
    import io

    from clover_stsmc.cli import build_parser
    from sitl.__main__ import build_parser as sitl_parser

    argv = [PLACEHOLDERS.get(a) or a for a in shlex.split(command)[1:]]
    if "-h" in argv or "--help" in argv:
        return "--help exits: show the command, not its help"
    sitl = argv[:1] == ["sitl"]
    parser = sitl_parser("clover-stsmc sitl") if sitl else build_parser()
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(argv[1:] if sitl else argv)
    except SystemExit as exc:
        return err.getvalue().strip().splitlines()[-1] if err.getvalue().strip() else f"exit {exc.code}"
    return None


def _command_pages():
    return [README, DOCS / "tutorial.md", *_howtos()]


def test_the_tutorial_shows_its_commands():
    # The checks below must have something to check: the tutorial's path is commands.
    commands = [c for c, _ in _commands_in((DOCS / "tutorial.md").read_text())]
    for want in ("clover-stsmc fly --sitl --pose aruco --out flight-out", "clover-stsmc selfcheck", "clover-stsmc calibrate"):
        assert any(c.startswith(want) for c in commands), (want, commands)


def test_every_command_of_the_tutorial_and_the_howtos_parses():
    bad = []
    for page in _command_pages():
        if not page.exists():
            continue
        for command, _ in _commands_in(page.read_text()):
            why = _parse(command)
            if why:
                bad.append(f"{page.relative_to(ROOT)}: {command}\n    {why}")
    assert not bad, "commands the real command line refuses:\n" + "\n".join(bad)


def test_the_dry_runs_marked_runnable_are():
    marked = []
    for page in _command_pages():
        if not page.exists():
            continue
        for command, dry in _commands_in(page.read_text()):
            if not dry:
                continue
            marked.append(command)
            argv = shlex.split(command)[1:]
            assert "--sitl" in argv or argv[:1] == ["sitl"], f"{page.name}: {command}: a dry run flies --sitl"
            held = [a for a in argv if a in PLACEHOLDERS or "…" in a or re.search(r"[A-Z]{3,}", a)]
            assert not held, f"{page.name}: {command}: a runnable dry run has no placeholder ({held})"
            assert _parse(command) is None, f"{page.name}: {command}: {_parse(command)}"
    assert any("--pose aruco" in c for c in marked), "the tutorial's dry run is no longer marked runnable"


def test_the_command_checker_sees_a_bad_command():
    page = "```sh\nclover-stsmc fly --sitl --no-such-flag\nclover-stsmc fly --trajectory helix|circle\n```\n" \
           "and `clover-stsmc design --ulog FLIGHT.ulg` and `clover-stsmc sitl --speed 2`\n"
    commands = [c for c, _ in _commands_in(page)]
    assert commands == ["clover-stsmc fly --sitl --no-such-flag", "clover-stsmc fly --trajectory helix|circle",
                        "clover-stsmc design --ulog FLIGHT.ulg", "clover-stsmc sitl --speed 2"], commands
    assert "no-such-flag" in _parse(commands[0])
    assert _parse(commands[1])  # a synopsis is not a command
    assert _parse(commands[2]) is None and _parse(commands[3]) is None
    assert _parse("clover-stsmc map generate --rows 2") is not None  # --cols and --out are required


# --------------------------------------------------------------------------------------------- pages
def test_no_howto_page_is_over_12_kb():
    big = [f"{p.relative_to(ROOT)}: {p.stat().st_size} bytes" for p in _howtos() if p.stat().st_size > HOWTO_MAX_BYTES]
    assert not big, f"how-to pages over {HOWTO_MAX_BYTES} bytes (one task a page; detail to reference/, " \
                    f"measurements to notes/): {big}"


def test_user_pages_name_no_issue_and_tell_no_history():
    found = []
    for p in _user_pages():
        for n, line in enumerate(p.read_text().splitlines(), 1):
            if ISSUE.search(line):
                found.append(f"{p.relative_to(ROOT)}:{n}: {ISSUE.search(line).group(0)}")
            low = line.lower()
            found += [f"{p.relative_to(ROOT)}:{n}: '{ph}'" for ph in HISTORY_PHRASES if ph in low]
    assert not found, "history in user pages (say how it is; the history goes to docs/notes/):\n" + "\n".join(found)


@pytest.mark.parametrize("line", ["see issue 12 for why", "before the last pass it was", "Issue 7's floor"])
def test_the_history_check_sees_history(line):
    assert ISSUE.search(line) or any(ph in line.lower() for ph in HISTORY_PHRASES)


def _yaml_after(page: Path, heading: str) -> str:
    return re.search(r"```yaml\n(.*?)```", page.read_text().split(heading, 1)[1], re.S).group(1)


def test_docs_examples_load(tmp_path):
    # The configuration and mission examples are what users copy: they must load as written.
    from clover_stsmc.config import load_config
    from clover_stsmc.node.mission import load_mission

    (tmp_path / "c.yaml").write_text(_yaml_after(DOCS / "reference" / "configuration.md", "## Example"))
    (tmp_path / "m.yaml").write_text(_yaml_after(DOCS / "reference" / "px4-interface.md", "## Missions"))
    cfg = load_config(tmp_path / "c.yaml")
    assert cfg.node.component_id == 191 and cfg.control.limits.tilt_max_deg == 45
    assert load_mission(tmp_path / "m.yaml").trajectory == "helix"
