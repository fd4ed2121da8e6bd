"""The README and docs/ pages: size, links, and every command line they show.

Fast (no numerics are imported: ``sweep.cli`` builds its parser from the standard library).
Each check names the file and line of what it finds wrong."""
from __future__ import annotations

import contextlib
import functools
import io
import re
import shlex
from pathlib import Path

import pytest

from sweep.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README] + sorted((ROOT / "docs").glob("*.md"))
README_MAX_BYTES = 15 * 1024

#: what a command line of this tool starts with (a word boundary after it)
PREFIXES = ("python run_sweep.py", "rheosweep", "python -m sweep")
_PREFIX_RE = re.compile(r"^(?:\$\s+)?(python run_sweep\.py|rheosweep|python -m sweep)(?=\s|$)")
_FENCE_RE = re.compile(r"^\s*(```|~~~)")


# ------------------------------------------------------------------ reading markdown
def blocks(text: str):
    """Yield (kind, line_number, text) for the page: kind "code" for every line of a fenced or
    indented code block, "para" for each paragraph of prose (its lines stripped and joined by
    newlines, the number its first line's), "heading" for each ATX heading (outside code)."""
    lines = text.split("\n")
    fence = None
    para, para_start = [], 0
    prev_blank = True

    def flush():
        nonlocal para
        if para:
            yield "para", para_start, "\n".join(para)
        para = []

    for i, line in enumerate(lines, 1):
        m = _FENCE_RE.match(line)
        if fence is not None:
            if m and m.group(1) == fence:
                fence = None
            else:
                yield "code", i, line
            prev_blank = False
            continue
        if m:
            yield from flush()
            fence = m.group(1)
            continue
        if not line.strip():
            yield from flush()
            prev_blank = True
            continue
        if re.match(r"^(    |\t)", line) and (prev_blank or not para):
            # an indented code block (also checked as prose: a list item's continuation
            # indented this far still shows commands in backticks)
            yield from flush()
            yield "code", i, line
            yield "para", i, line
            prev_blank = False
            continue
        h = re.match(r"^(#{1,6})\s+(.*?)\s*#*\s*$", line)
        if h:
            yield from flush()
            yield "heading", i, h.group(2)
            prev_blank = False
            continue
        if not para:
            para_start = i
        para.append(line.strip())
        prev_blank = False
    yield from flush()


def inline_code(text: str, first_line: int = 1):
    """(line, contents) of every inline code span of a paragraph whose lines ``blocks`` joined
    with single spaces (the line a span starts on, counted from ``first_line``)."""
    return [(first_line + text.count("\n", 0, m.start()), m.group(2).replace("\n", " ").strip())
            for m in re.finditer(r"(`+)(.+?)\1", text, re.S)]


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: markdown stripped, lower case, punctuation dropped
    (letters, digits, '_', '-' and spaces kept), spaces to hyphens."""
    h = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)       # links: their text
    h = re.sub(r"<[^>]+>", "", h)                                # inline HTML
    h = h.strip().lower()
    h = re.sub(r"[^\w\- ]", "", h)
    return h.replace(" ", "-")


def anchors(path: Path) -> set:
    seen: dict = {}
    out = set()
    for kind, _, text in blocks(path.read_text(encoding="utf-8")):
        if kind != "heading":
            continue
        s = github_slug(text)
        n = seen.get(s, 0)
        out.add(s if n == 0 else f"{s}-{n}")
        seen[s] = n + 1
    return out


_LINK_RE = re.compile(r"(?<!!)\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def links(path: Path):
    """(line, target) of every markdown link in prose (code is not markdown)."""
    for kind, line, text in blocks(path.read_text(encoding="utf-8")):
        if kind in ("para", "heading"):
            # links inside code spans are not links (the span's newlines are kept, for the line)
            prose = re.sub(r"(`+)(.+?)\1", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
            for m in _LINK_RE.finditer(prose):
                yield line + prose.count("\n", 0, m.start()), m.group(1)


def broken_links(path: Path) -> list:
    """Every relative link of ``path`` whose file or #anchor does not exist, as 'file:line: why'."""
    bad = []
    for line, target in links(path):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):       # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = f"{path.relative_to(ROOT)}:{line}"
        if not dest.exists():
            bad.append(f"{where}: link {target!r}: no file {file_part!r}")
            continue
        if anchor:
            if dest.suffix.lower() != ".md" or dest.is_dir():
                bad.append(f"{where}: link {target!r}: an anchor into a file that is not markdown")
            elif anchor not in anchors(dest):
                bad.append(f"{where}: link {target!r}: no heading {anchor!r} in {dest.name}")
    return bad


# ------------------------------------------------------------------ command lines
@functools.lru_cache(maxsize=1)
def _parser():
    return build_parser()          # parse_args leaves the parser as it was: one serves every line


def command_lines(path: Path):
    """(line, command) of every command of this tool the page shows, in code blocks and inline
    code: continuations joined, `&&`/`;`/`|` chains split, each part that starts with a prefix."""
    items = []
    pending, pending_line = "", 0
    for kind, line, text in blocks(path.read_text(encoding="utf-8")):
        if kind == "code":
            s = text.strip()
            if pending:
                s, line = pending + " " + s, pending_line
                pending = ""
            if s.endswith("\\"):
                pending, pending_line = s[:-1].rstrip(), line
                continue
            items.append((line, s))
        elif kind == "para":
            items.extend(inline_code(text, line))
    out = []
    for line, s in items:
        for part in re.split(r"&&|\|\||;|\|", s):
            part = part.strip()
            if _PREFIX_RE.match(part):
                out.append((line, part))
    return out


def to_argv(command: str) -> list:
    """The arguments after the prefix: `# comments` and `[--option]` placeholders stripped."""
    command = re.sub(r"\s#.*$", "", command)
    command = re.sub(r"\[[^\]]*\]", "", command)
    words = shlex.split(command, comments=True)
    if words and words[0] == "$":
        words = words[1:]
    n = 1 if words[0] == "rheosweep" else 2 if words[:2] == ["python", "run_sweep.py"] else 3
    return words[n:]


def parse_failure(command: str) -> str | None:
    """None if ``command`` parses with the real parser, else why not. The CLI's own rule
    applies (``sweep.cli.main``): no arguments, or a first argument starting with '-' other
    than -h/--help/--version, means ``run``. ``--help`` and ``--version`` are run (cheap:
    the parser prints and exits 0)."""
    try:
        argv = to_argv(command)
    except ValueError as exc:                          # unbalanced quotes
        return f"cannot split: {exc}"
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help", "--version")):
        argv = ["run"] + argv
    asks_help = any(a in ("-h", "--help", "--version") for a in argv)
    err, out = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            _parser().parse_args(argv)
    except SystemExit as exc:
        if asks_help and exc.code in (0, None):
            return None
        msg = err.getvalue().strip().splitlines()
        return f"argparse exit {exc.code}: {msg[-1] if msg else ''}"
    return None


# ------------------------------------------------------------------ the tests
def test_readme_is_at_most_15_kb():
    size = README.stat().st_size
    assert size <= README_MAX_BYTES, (f"README.md is {size} bytes, over {README_MAX_BYTES}: move text "
                                      "into docs/ and link to it")


def test_pages_exist():
    names = {p.name for p in PAGES}
    assert "README.md" in names and "three_element_model.md" in names
    assert len(PAGES) >= 3, "the docs/ pages the README links to are missing"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    assert broken_links(page) == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_command_lines_parse(page):
    bad = [f"{page.relative_to(ROOT)}:{line}: {cmd!r}: {why}"
           for line, cmd in command_lines(page) if (why := parse_failure(cmd))]
    assert bad == [], "\n".join(bad)


def test_readme_shows_commands():
    """The extraction finds the README's commands (an extractor that finds none passes vacuously)."""
    found = [c for _, c in command_lines(README)]
    assert len(found) >= 10
    assert any(c.startswith("python run_sweep.py run ") for c in found)
    assert "python run_sweep.py" in found                      # from `pip install -e . && python run_sweep.py`


def test_setup_commands_are_kept():
    text = README.read_text(encoding="utf-8")
    assert "## Set-up (fresh machine, Python 3.11)" in text
    assert "    pip install -e . && python run_sweep.py\n" in text
    assert '    pip install -e ".[test]" && python -m pytest\n' in text


# ------------------------------------------------------------------ the checks can fail
def test_parse_check_rejects_made_up_options_and_commands():
    assert parse_failure("python run_sweep.py run spec.toml --out x.h5 --jobs 2") is None
    assert parse_failure("rheosweep --version") is None
    assert parse_failure("python -m sweep --quiet") is None              # `run` by the CLI's rule
    assert parse_failure("python run_sweep.py analyze r.h5   # report [--target]") is None
    for bad in ("python run_sweep.py run spec.toml --no-such-option",
                "rheosweep frobnicate",
                "python -m sweep table",                                  # its file is required
                "python run_sweep.py --jobs two"):
        assert parse_failure(bad), bad


def test_extraction_and_link_check_find_faults(tmp_path, monkeypatch):
    page = tmp_path / "page.md"
    page.write_text("# Title\n\n## A section (2D, `x`)\n\ntext `python run_sweep.py table\nr.h5` and "
                    "[ok](#a-section-2d-x), [gone](missing.md), [no anchor](#nowhere).\n\n"
                    "    python run_sweep.py run s.toml --bogus   # comment\n\n"
                    "```\npip install -e . && rheosweep scenes \\\n  f.toml | head\n```\n",
                    encoding="utf-8")
    cmds = [c for _, c in command_lines(page)]
    assert cmds == ["python run_sweep.py table r.h5", "python run_sweep.py run s.toml --bogus   # comment",
                    "rheosweep scenes f.toml"]
    assert [parse_failure(c) is None for c in cmds] == [True, False, True]
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    bad = broken_links(page)
    assert len(bad) == 2 and "missing.md" in bad[0] and "nowhere" in bad[1]


def test_spec_reference_is_current():
    """docs/spec_reference.md is what the schema generates (regenerate with the command it names)."""
    from sweep.engine.schema import reference_markdown

    page = ROOT / "docs" / "spec_reference.md"
    assert page.read_text() == reference_markdown(), \
        "docs/spec_reference.md is stale: python -m sweep.engine.schema docs/spec_reference.md"


def test_spec_reference_lists_every_field_the_reader_accepts():
    from sweep.engine.spec import TOP_KEYS

    text = (ROOT / "docs" / "spec_reference.md").read_text()
    listed = set(re.findall(r"^\| `(\w+)` \|", text, flags=re.M))
    assert TOP_KEYS | {"starts", "maxfev"} == listed


# ------------------------------------------------------------------ figures quoted from the JSON
def _quote_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("quote", ROOT / "benchmarks" / "quote.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quoted_tables_are_what_their_json_renders():
    """Every <!-- quote benchmarks/NAME.json --> block of docs/ equals its JSON's rendering."""
    quote = _quote_module()
    for page in sorted((ROOT / "docs").glob("*.md")):
        _, changed = quote.quote(page.read_text())
        assert not changed, f"{page.name}: stale quotes of {changed}: python benchmarks/quote.py"
    quoted = {n for page in PAGES
              for n in re.findall(r"^<!-- quote benchmarks/([\w.]+) -->$", page.read_text(), flags=re.M)}
    assert quoted == set(quote.RENDER), "each committed benchmark JSON is quoted somewhere"


def test_a_retyped_figure_in_a_quote_is_found(tmp_path):
    quote = _quote_module()
    text = (ROOT / "docs" / "accuracy.md").read_text()
    assert "| 0.130 | 0.122 |" in text
    _, changed = quote.quote(text.replace("| 0.130 | 0.122 |", "| 0.130 | 0.121 |"))
    assert changed == ["locking_3d.json"]


# ------------------------------------------------------------------ every command shown is run
def _runs_command(source: str, command: str) -> bool:
    """Whether a test module's source runs ``command`` of the command line: the command as the
    first argument of a call of the entry (``cli("study", ...)``, ``main(["study", ...])``,
    ``[..., "run_sweep.py"), "study", ...]``, ``"-m", "sweep", "study"``), not followed by
    ``--help``; or a call of the function the command runs (``run_study(``)."""
    c = re.escape(command)
    first = (rf"""(?:\bcli\(\s*|main\(\[\s*|run_sweep\.py["']\)?,\s*|["']-m["'],\s*["']sweep["'],\s*)"""
             rf"""["']{c}["'](?!\s*,\s*["']--help)""")
    return re.search(first, source) is not None or re.search(rf"\brun_{c}\(", source) is not None


def test_every_command_the_docs_show_is_run_by_a_test():
    """Each subcommand shown in the README or docs/ is run as a command by some test module
    (the recipe's commands exactly as printed: tests/test_readme_recipe.py; an analysis in the
    quick form a test can afford); a command shown with a placeholder file (x.h5, my_sweep.toml)
    is parsed above, and its subcommand is run here on real files."""
    shown = set()
    for page in PAGES:
        for _, command in command_lines(page):
            argv = to_argv(command)
            sub = argv[0] if argv and not argv[0].startswith("-") else "run"
            shown.add(sub)
    assert {"run", "scenes", "table", "verdict", "study", "reduction"} <= shown
    sources = {p.name: p.read_text() for p in (ROOT / "tests").glob("test_*.py") if p.name != "test_docs.py"}
    never = sorted(c for c in shown if not any(_runs_command(s, c) for s in sources.values()))
    assert not never, f"shown in the docs, run by no test: {never}"


def test_the_run_check_tells_a_module_that_runs_a_command_from_one_that_does_not():
    assert _runs_command('subprocess.run([sys.executable, "run_sweep.py", "study", "--quick"])', "study")
    assert _runs_command('p = cli("study", "--quick")', "study")
    assert not _runs_command('subprocess.run([sys.executable, "run_sweep.py", "table"])', "study")
    assert not _runs_command('for cmd in ("run", "study", "table"):', "study")    # a list of names
    assert not _runs_command('cli("study", "--help")', "study")                  # its help only
    assert _runs_command('rep = run_study(tmp_path, quick=True)', "study")


def test_reference_command_takes_help_as_an_option_not_a_file(tmp_path, monkeypatch, capsys):
    """``python -m sweep.engine.schema --help`` once wrote the reference into a file named --help."""
    from sweep import write_reference

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        write_reference("# text\n", ["schema.py", "--help"])
    assert stop.value.code == 0 and "usage" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []
    write_reference("# text\n", ["schema.py", "ref.md"])
    assert (tmp_path / "ref.md").read_text() == "# text\n"
