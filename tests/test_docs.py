"""The manual stays true to the code: every fenced ``davs …`` command in README.md and
docs/*.md parses with the real CLI parser, names no deprecated env id outside a section
marked as history, and every relative link in them and in CHANGELOG.md resolves, anchor
included. The README keeps its shape (length, line width, section order), and neither it nor
docs/ cites an issue by number.

Fast: nothing runs. The parser is built as ``davs.cli.main`` builds it and only
``parse_args`` is called, never the handler; building it imports neither torch nor pybullet.
Flag abbreviations are switched off, so a renamed flag fails even where its old name is a
prefix of the new one.

What counts as a command: a line inside a code fence that starts with ``davs`` (after an
optional ``$ `` prompt), with ``\\`` continuations joined. Fences whose info string is
``text`` or ``output`` hold program output and are skipped; so are comment lines, a trailing
``# comment`` and whatever follows a shell operator (``>``, ``|``, ``&&``, ``;``).
Placeholders (``M``, ``K``, ``CK``, ``$VAR``, ``<cell>``, …) are replaced from
``PLACEHOLDERS``; ``$VAR`` takes the value of a ``VAR=…`` assignment earlier in the same fence
first.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import shlex
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: the files whose fenced commands are checked
COMMAND_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: the files whose relative links are checked
LINK_FILES = [*COMMAND_FILES, ROOT / "CHANGELOG.md"]

#: whole-token placeholders of the manual and what the test puts in their place
PLACEHOLDERS: dict[str, str] = {
    "M": "davs",                 # a method
    "K": "0",                    # a seed
    "N": "3",                    # a count (poses, episodes)
    "B": "fixed",                # a birth mode
    "W": "1",                    # DAVS's omega
    "ENV": "CubeBagClean-v5",    # an env id
    "ID": "CubeBagClean-v5",     # an env id
    "CK": "results/v1/clean_fixcam_fixee/davs_seed0",  # a checkpoint
    "RUN": "davs_seed0",         # a run folder's name
    "DIR": "runs/run",           # a folder
}
#: fence info strings that mark program output, not commands
OUTPUT_FENCES = {"text", "output"}
#: tokens that end the command proper (what follows is the shell's)
SHELL_OPERATORS = {">", ">>", "2>", "2>&1", "|", "||", "&&", ";", "&"}

_FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")
_ASSIGN = re.compile(r"(?:^|;)\s*([A-Za-z_]\w*)=(\S+?)\s*(?=;|$)")
_VAR = re.compile(r"\$\{(\w+)\}|\$(\w+)")
_ANGLE = re.compile(r"<[^<>\s]+>")


@dataclass(frozen=True)
class Command:
    file: str      # relative to the repository
    line: int      # 1-based line of the command's first physical line
    text: str      # the command as written (continuations joined)
    argv: tuple[str, ...]  # after ``davs``, placeholders replaced

    def where(self) -> str:
        return f"{self.file}:{self.line}"


def _substitute(token: str, env: dict[str, str]) -> str:
    if token in PLACEHOLDERS:
        return PLACEHOLDERS[token]

    def var(m: re.Match) -> str:
        name = m.group(1) or m.group(2)
        if name in env:
            return env[name]
        if name in PLACEHOLDERS:
            return PLACEHOLDERS[name]
        raise KeyError(f"no value for ${name}: add it to PLACEHOLDERS in tests/test_docs.py")

    return _ANGLE.sub("x", _VAR.sub(var, token))


def _argv(text: str, env: dict[str, str]) -> list[str]:
    tokens = shlex.split(text, comments=True)
    out: list[str] = []
    for tok in tokens[1:]:
        if tok in SHELL_OPERATORS or tok.startswith(">"):
            break
        out.append(_substitute(tok, env))
    return out


def extract_commands(markdown: str, file: str = "<text>") -> list[Command]:
    """Every fenced ``davs …`` command of a markdown text (see the module docstring)."""
    commands: list[Command] = []
    fence: str | None = None
    skip = False
    env: dict[str, str] = {}
    pending: list[str] = []
    start = 0
    for no, raw in enumerate(markdown.splitlines(), 1):
        m = _FENCE.match(raw)
        if fence is None:
            if m:
                fence, skip, env = m.group(1), m.group(2).lower() in OUTPUT_FENCES, {}
            continue
        if m and m.group(1).startswith(fence) and not m.group(2):
            fence, pending = None, []
            continue
        if skip:
            continue
        line = raw.strip()
        if not pending:
            start = no
        if line.endswith("\\"):
            pending.append(line[:-1].strip())
            continue
        logical = " ".join([*pending, line]).strip()
        pending = []
        if logical.startswith("$ "):
            logical = logical[2:].lstrip()
        if not logical or logical.startswith("#"):
            continue
        if logical != "davs" and not logical.startswith("davs "):
            for name, value in _ASSIGN.findall(logical):
                env[name] = value
            continue
        argv = _argv(logical, env)
        commands.append(Command(file, start, logical, tuple(argv)))
    return commands


def doc_commands() -> list[Command]:
    out: list[Command] = []
    for path in COMMAND_FILES:
        out += extract_commands(path.read_text(encoding="utf-8"), str(path.relative_to(ROOT)))
    return out


class _ParseError(Exception):
    pass


def _walk(parser: argparse.ArgumentParser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _walk(sub)


def strict_parser() -> argparse.ArgumentParser:
    """The CLI's parser, built as ``davs.cli.main`` builds it, with abbreviations off and
    errors raised instead of printed and exited."""
    from davs.cli import build_parser

    parser = build_parser()
    for p in _walk(parser):
        p.allow_abbrev = False

        def error(message: str, p: argparse.ArgumentParser = p) -> None:
            raise _ParseError(f"{p.prog}: error: {message}")

        p.error = error  # type: ignore[method-assign]
    return parser


def check_command(parser: argparse.ArgumentParser, argv: list[str] | tuple[str, ...]) -> str | None:
    """None if ``davs ARGV`` names a subcommand and its flags parse, else why not."""
    argv = list(argv)
    # The subcommand first, for a clear message (``bench`` has its own level).
    p, rest = parser, argv
    while True:
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or not rest or rest[0].startswith("-"):
            break
        if rest[0] not in subs[0].choices:
            return (f"no subcommand {rest[0]!r} under {p.prog!r}; "
                    f"choose from {sorted(subs[0].choices)}")
        p, rest = subs[0].choices[rest[0]], rest[1:]
    sink = io.StringIO()
    try:
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            args = parser.parse_args(argv)
    except _ParseError as exc:
        return str(exc)
    except SystemExit as exc:  # --help, --version
        return None if exc.code in (0, None) else f"exit {exc.code}: {sink.getvalue().strip()}"
    if not callable(getattr(args, "func", None)):
        return "parsed, but no handler is set (an incomplete subcommand?)"
    return None


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    return strict_parser()


def test_the_manual_has_commands_on_every_page() -> None:
    cmds = doc_commands()
    files = {c.file for c in cmds}
    for page in ("README.md", "docs/task.md", "docs/learning.md", "docs/grid.md",
                 "docs/real-robot.md", "docs/benchmarks.md", "docs/layout.md"):
        assert page in files, f"{page} has no fenced davs command"
    subcommands = {c.argv[0] for c in cmds if c.argv}
    assert {"demo", "probe-task", "train", "evaluate", "report", "record", "grid", "deploy",
            "calibrate-handeye", "finetune", "bench", "plot-davs"} <= subcommands


def test_every_fenced_davs_command_parses(parser, tmp_path, monkeypatch) -> None:
    # Output-path types probe writability with a temporary file: let them do it in tmp_path.
    monkeypatch.chdir(tmp_path)
    cmds = doc_commands()
    assert cmds
    failures = [f"{c.where()}: {c.text}\n    -> {why}"
                for c in cmds if (why := check_command(parser, c.argv)) is not None]
    assert not failures, (f"{len(failures)} of {len(cmds)} documented commands do not parse:\n"
                          + "\n".join(failures))


def test_learning_md_chain_evaluates_into_the_run_folder_that_the_report_reads(
        parser, tmp_path, monkeypatch) -> None:
    """docs/learning.md's opening block, train -> evaluate -> report, works as written: the
    evaluation goes into the folder that ``davs train`` trained, under the folder that
    ``davs report --runs`` searches, and the run trains ``davs train``'s default budget."""
    monkeypatch.chdir(tmp_path)
    page = ROOT / "docs" / "learning.md"
    text = page.read_text(encoding="utf-8")
    first_section = next(i for i, x in enumerate(text.splitlines(), 1) if x.startswith("## "))
    block = [c for c in extract_commands(text, "docs/learning.md") if c.line < first_section]
    train, = (parser.parse_args(c.argv) for c in block if c.argv[0] == "train")
    report, = (parser.parse_args(c.argv) for c in block if c.argv[0] == "report")
    run = Path(train.out)
    evals = [a for a in (parser.parse_args(c.argv) for c in block if c.argv[0] == "evaluate")
             if a.checkpoint is not None]
    assert [Path(a.checkpoint) for a in evals] == [run]
    assert Path(evals[0].out).parent == run and Path(evals[0].out).suffix == ".json"
    assert run.is_relative_to(Path(report.runs)) and run != Path(report.runs)
    assert train.steps is None  # the default: the paper plan's budget


@pytest.mark.parametrize("argv, fails", [
    (["demo", "--episodes", "3", "--out", "runs/demo"], False),
    (["demo", "--episode-count", "3"], True),          # a renamed flag
    (["demo", "--epi", "3"], True),                    # an abbreviation of a real flag
    (["demo", "--env", "CubeBagClean-v9"], True),      # a choice that does not exist
    (["demos"], True),                                 # a subcommand that does not exist
    (["bench", "speed"], True),
    (["bench"], True),
    (["--version"], False),
])
def test_the_check_catches_what_it_should(parser, tmp_path, monkeypatch, argv, fails) -> None:
    monkeypatch.chdir(tmp_path)
    assert (check_command(parser, argv) is not None) == fails


def test_extraction_joins_continuations_and_skips_output_and_comments() -> None:
    md = "\n".join([
        "text davs demo --not-a-command",
        "```bash",
        "# davs demo --commented-out",
        "CK=results/v1/x; D=docs/real",
        "davs evaluate --checkpoint $CK --episodes N \\",
        "    --out $D/e.json   # trailing comment",
        "davs deploy --print-config > rig.toml",
        "pip install -e .",
        "davs train --method M --seed K --out results/<cell>/M_seedK",
        "```",
        "```text",
        "davs on CubeBagClean-v2: success 100 %",
        "```",
    ])
    cmds = extract_commands(md, "x.md")
    assert [(c.line, c.argv) for c in cmds] == [
        (5, ("evaluate", "--checkpoint", "results/v1/x", "--episodes", "3", "--out",
             "docs/real/e.json")),
        (7, ("deploy", "--print-config")),
        (9, ("train", "--method", "davs", "--seed", "0", "--out", "results/x/M_seedK")),
    ]


def test_an_unknown_variable_is_named() -> None:
    with pytest.raises(KeyError, match=r"\$NOPE"):
        extract_commands("```\ndavs demo --out $NOPE\n```\n")


# ---- links

_INLINE_LINK = re.compile(
    r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REF_DEF = re.compile(r"^[ \t]{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.M)
_CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1", re.S)


def _without_code(markdown: str) -> str:
    """The text with fenced blocks and code spans blanked (line numbers kept)."""
    out, fence = [], None
    for line in markdown.splitlines():
        m = _FENCE.match(line)
        if fence is None and m:
            fence = m.group(1)
            out.append("")
        elif fence is not None:
            if m and m.group(1).startswith(fence) and not m.group(2):
                fence = None
            out.append("")
        else:
            out.append(line)
    return _CODE_SPAN.sub(lambda m: " " * len(m.group(0)), "\n".join(out))


def relative_links(markdown: str) -> list[tuple[int, str]]:
    """(line, target) of every relative link, image and reference definition."""
    text = _without_code(markdown)
    found = []
    for rx in (_INLINE_LINK, _REF_DEF):
        for m in rx.finditer(text):
            target = m.group(1)
            if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith("#"):
                continue  # a URL (https:, mailto:) or an anchor in the same page
            found.append((text.count("\n", 0, m.start()) + 1, target))
    return sorted(found)


def doc_links() -> list[tuple[Path, int, str]]:
    return [(path, line, target) for path in LINK_FILES
            for line, target in relative_links(path.read_text(encoding="utf-8"))]


def test_the_manual_has_links() -> None:
    files = {p.name for p, _, _ in doc_links()}
    assert {"README.md", "task.md", "learning.md", "grid.md", "CHANGELOG.md"} <= files


def test_every_relative_link_resolves() -> None:
    links = doc_links()
    assert links
    broken = []
    for path, line, target in links:
        rel = unquote(target.split("#", 1)[0].split("?", 1)[0])
        if not (path.parent / rel).exists():
            broken.append(f"{path.relative_to(ROOT)}:{line}: {target}")
    assert not broken, f"{len(broken)} of {len(links)} links do not resolve:\n" + "\n".join(broken)


def test_link_extraction() -> None:
    md = "\n".join([
        "[a](docs/a.md#x) ![b](images/b.png) [web](https://x.org) [top](#top)",
        "`[not](a/link.md)` and [c](../c.md \"title\")",
        "```",
        "[in](code.md)",
        "```",
        "[ref]: ../results/v1/",
    ])
    assert relative_links(md) == [(1, "docs/a.md#x"), (1, "images/b.png"),
                                  (2, "../c.md"), (6, "../results/v1/")]


# ---- anchors

_HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")


def headings(markdown: str) -> list[tuple[int, int, str]]:
    """(line, level, text) of every ATX heading outside code fences."""
    out, fence = [], None
    for no, line in enumerate(markdown.splitlines(), 1):
        m = _FENCE.match(line)
        if fence is None and m:
            fence = m.group(1)
            continue
        if fence is not None:
            if m and m.group(1).startswith(fence) and not m.group(2):
                fence = None
            continue
        h = _HEADING.match(line)
        if h:
            out.append((no, len(h.group(1)), h.group(2)))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: link text kept, code marks and punctuation dropped,
    lower case, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading).replace("`", "").strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(markdown: str) -> set[str]:
    """Every heading anchor of a page (a repeated heading gets ``-1``, ``-2``, …)."""
    seen: dict[str, int] = {}
    out = set()
    for _, _, text in headings(markdown):
        s = slug(text)
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def test_slugs_follow_github() -> None:
    assert slug("Task v5 (current): a CubeBagObst whose reward is a ladder") == \
        "task-v5-current-a-cubebagobst-whose-reward-is-a-ladder"
    assert slug("The geometry: `davs bench davs`") == "the-geometry-davs-bench-davs"
    assert slug("The main job: the demo") == "the-main-job-the-demo"
    assert slug("Reset (since v2: the cube laid in)") == "reset-since-v2-the-cube-laid-in"
    assert anchors("# A\n## B\n```\n# not a heading\n```\n## B\n") == {"a", "b", "b-1"}


def test_every_anchor_resolves() -> None:
    """A link to ``page.md#anchor`` (or ``#anchor`` in the same page) names a heading there:
    a renamed heading fails here, not in a reader's browser."""
    pages: dict[Path, set[str]] = {}
    broken, checked = [], 0
    for path in LINK_FILES:
        text = path.read_text(encoding="utf-8")
        for line, target in [*relative_links(text), *_anchor_links(text)]:
            if "#" not in target:
                continue
            file, anchor = target.split("#", 1)
            page = (path.parent / unquote(file)).resolve() if file else path
            if page.suffix != ".md" or not page.exists():
                continue
            if page not in pages:
                pages[page] = anchors(page.read_text(encoding="utf-8"))
            checked += 1
            if unquote(anchor) not in pages[page]:
                broken.append(f"{path.relative_to(ROOT)}:{line}: {target}")
    assert checked > 20
    assert not broken, f"{len(broken)} anchors name no heading:\n" + "\n".join(broken)


def _anchor_links(markdown: str) -> list[tuple[int, str]]:
    """(line, target) of every same-page ``[x](#anchor)`` link."""
    text = _without_code(markdown)
    return [(text.count("\n", 0, m.start()) + 1, m.group(1)) for m in _INLINE_LINK.finditer(text)
            if m.group(1).startswith("#")]


# ---- deprecated env ids only in history

#: a section is history when its heading, or a heading above it, has one of these words
HISTORY_WORDS = ("history", "deprecated")


def section_path(markdown: str, line: int) -> list[str]:
    """The headings that contain ``line``, outermost first."""
    stack: list[tuple[int, str]] = []
    for no, level, text in headings(markdown):
        if no > line:
            break
        while stack and stack[-1][0] >= level:
            stack.pop()
        stack.append((level, text))
    return [text for _, text in stack]


def in_history(markdown: str, line: int) -> bool:
    return any(w in h.lower() for h in section_path(markdown, line) for w in HISTORY_WORDS)


def deprecated_ids(command: Command) -> list[str]:
    """The deprecated env ids a command names, as a flag's value or inside a path."""
    from davs.env_specs import SPECS

    found = re.findall(r"CubeBag\w+-v\d+", " ".join(command.argv))
    return sorted({t for t in found if t in SPECS and SPECS[t].deprecated})


def test_no_command_outside_history_names_a_deprecated_env_id() -> None:
    """What a reader is told to run today runs the current task; a command on an older id
    belongs under a heading that says history (or deprecated)."""
    stale = []
    for path in COMMAND_FILES:
        text = path.read_text(encoding="utf-8")
        for c in extract_commands(text, str(path.relative_to(ROOT))):
            ids = deprecated_ids(c)
            if ids and not in_history(text, c.line):
                where = " > ".join(section_path(text, c.line)) or "(no heading)"
                stale.append(f"{c.where()} [{where}]: {c.text}\n    -> names {ids}")
    assert not stale, (f"{len(stale)} commands outside a history section name a deprecated "
                       "env id:\n" + "\n".join(stale))


def test_the_history_check_catches_what_it_should() -> None:
    md = "\n".join([
        "# Page",                                             # 1
        "```bash",                                            # 2
        "davs demo --env CubeBagClean-v2",                    # 3: stale
        "davs demo --env CubeBagClean-v5",                    # 4: current
        "```",                                                # 5
        "## Task v2 (deprecated, history)",                   # 6
        "### The demo on v2",                                 # 7
        "```bash",                                            # 8
        "davs probe-task --env ID --out docs/probe/CubeBagObst-v1.json",  # 9: history
        "```",                                                # 10
        "## The probe",                                       # 11
        "```bash",                                            # 12
        "davs probe-task --env ID --out docs/probe/CubeBagObst-v1.json",  # 13: stale
        "```",                                                # 14
    ])
    cmds = {c.line: c for c in extract_commands(md, "x.md")}
    assert deprecated_ids(cmds[3]) == ["CubeBagClean-v2"] and not in_history(md, 3)
    assert deprecated_ids(cmds[4]) == []
    assert deprecated_ids(cmds[9]) == ["CubeBagObst-v1"] and in_history(md, 9)
    assert section_path(md, 9) == ["Page", "Task v2 (deprecated, history)", "The demo on v2"]
    assert deprecated_ids(cmds[13]) == ["CubeBagObst-v1"] and not in_history(md, 13)


# ---- no issue numbers

_ISSUE_NUMBER = re.compile(r"\bissues?\s*[(#]?\s*\d+|\bissue-\d+|(?<![\w/&#])#\d+\b", re.I)


def test_readme_and_docs_cite_no_issue_by_number() -> None:
    """A reader of a clone cannot follow "issue 20": name the result, the file or the commit."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    hits = [f"{p.relative_to(ROOT)}:{no}: {line.strip()}"
            for p in pages
            for no, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if _ISSUE_NUMBER.search(_CODE_SPAN.sub("", line))]
    assert not hits, f"{len(hits)} lines cite an issue by number:\n" + "\n".join(hits)


@pytest.mark.parametrize("line, hit", [
    ("the first result (issue 20)", True), ("Issue 19's probe", True),
    ("## The speed issue (11): before", True), ("see #12", True),
    ("the task-v3 issue asks", False), ("[x](task.md#task-v5-current)", False),
    ("docs/probe/v3-issue/", False), ("commit 13f6b0d", False),
])
def test_the_issue_number_check(line, hit) -> None:
    assert bool(_ISSUE_NUMBER.search(line)) == hit


# ---- the README's demo rows against the committed demo output

README = ROOT / "README.md"
DEMO_DIR = ROOT / "docs" / "demo"
DEMO_SECTION = "The main job: the demo"


def section_text(markdown: str, title: str) -> str:
    """The text under heading ``title`` up to the next heading of the same or a higher
    level (line numbers not kept)."""
    lines = markdown.splitlines()
    hs = headings(markdown)
    start = next((no, level) for no, level, text in hs if text == title)
    end = next((no for no, level, _ in hs if no > start[0] and level <= start[1]),
               len(lines) + 1)
    return "\n".join(lines[start[0]:end - 1])


def _number(cell: str) -> float:
    return float(cell.replace("−", "-").replace("*", "").replace("%", "").strip())


def _decimals(cell: str) -> int:
    cell = cell.strip()
    return len(cell.split(".", 1)[1]) if "." in cell else 0


def demo_rows(markdown: str) -> list[dict]:
    """The demo table's rows: env, policy, success %, its interval, mean length and reward
    as written."""
    rows = []
    for line in section_text(markdown, DEMO_SECTION).splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 5 or not cells[0].startswith("CubeBag"):
            continue
        m = re.fullmatch(r"\**(\d+) %\**\s*\[(\d+), (\d+)\]", cells[2])
        assert m, f"cannot read the success cell {cells[2]!r}"
        rows.append({"env": cells[0], "policy": cells[1], "success": int(m.group(1)),
                     "ci": [int(m.group(2)), int(m.group(3))], "length": cells[3],
                     "reward": cells[4]})
    return rows


def demo_file(env: str, policy: str) -> Path:
    return DEMO_DIR / f"{env}_{policy}.json"


def test_the_readme_demo_rows_match_the_committed_demo_output() -> None:
    text = README.read_text(encoding="utf-8")
    rows = demo_rows(text)
    assert len(rows) >= 3
    for row in rows:
        path = demo_file(row["env"], row["policy"])
        assert path.exists(), f"no committed demo output {path.relative_to(ROOT)} for {row}"
        demo = json.loads(path.read_text(encoding="utf-8"))
        s = demo["summary"]
        assert (demo["env"], demo["policy"]) == (row["env"], row["policy"])
        # the README's conditions: fixed camera and EE births, nothing else changed
        assert demo["env_kwargs"] == {"camera_birth": "fixed", "ee_birth": "fixed"}
        assert s["episodes"] == len(demo["episodes"]) == 20
        assert [e["seed"] for e in demo["episodes"]] == list(range(20))
        where = f"README demo row {row['env']} {row['policy']}"
        assert round(100 * s["success_rate"]) == row["success"], where
        assert [round(100 * v) for v in s["success_rate_ci95"]] == row["ci"], where
        for key, cell in (("mean_length", row["length"]), ("mean_reward", row["reward"])):
            assert f"{s[key]:.{_decimals(cell)}f}" == f"{_number(cell):.{_decimals(cell)}f}", \
                f"{where}: {key} {s[key]} is not {cell}"
    # Every committed output is in the table, and every row has its command in the section.
    assert {p.name for p in DEMO_DIR.glob("*.json")} == \
        {demo_file(r["env"], r["policy"]).name for r in rows}
    cmds = extract_commands(section_text(text, DEMO_SECTION))
    ran = set()
    for c in cmds:
        argv = list(c.argv)
        if argv[:1] == ["demo"]:
            opt = dict(zip(argv[1::2], argv[2::2], strict=False))
            assert opt.get("--episodes") == "20" and opt.get("--seed") == "0", c.text
            ran.add((opt.get("--env", "CubeBagClean-v5"), opt.get("--policy", "oracle")))
    assert ran == {(r["env"], r["policy"]) for r in rows}


def test_the_readme_demo_output_block_matches_the_committed_oracle_run() -> None:
    text = section_text(README.read_text(encoding="utf-8"), DEMO_SECTION)
    block = re.search(r"```text\n(.*?)```", text, re.S).group(1)
    first = extract_commands(text)[0]
    opt = dict(zip(first.argv[1::2], first.argv[2::2], strict=False))
    demo = json.loads(demo_file(opt["--env"], opt.get("--policy", "oracle")).read_text())
    by_seed = {e["seed"]: e for e in demo["episodes"]}
    seeds = re.findall(r"^seed +(\d+) +success (\d) +length +(\d+) +reward +(\S+)$", block, re.M)
    assert len(seeds) >= 2
    for seed, success, length, reward in seeds:
        e = by_seed[int(seed)]
        assert (int(success), int(length), reward) == \
            (int(e["success"]), e["length"], f"{e['reward']:.1f}"), f"seed {seed}"
    summary = json.loads(re.search(r"^\{.*$", block, re.M).group(0).replace(", ...}", "}"))
    assert summary and all(demo["summary"][k] == v for k, v in summary.items()), summary


def test_the_v5_real_loop_tables_are_what_their_script_prints_from_the_committed_jsons(
        capsys) -> None:
    """docs/real/v5/README.md's three tables (deploys, fine-tuning curve, paired differences)
    are printed by the script beside them from the committed deploy, evaluation and monitor
    files: a table edited by hand, or a file rewritten without the table, fails here."""
    import runpy

    runpy.run_path(str(ROOT / "docs" / "real" / "v5" / "deploy_table.py"), run_name="__main__")
    printed = capsys.readouterr().out.strip().split("\n\n")
    readme = (ROOT / "docs" / "real" / "v5" / "README.md").read_text()
    assert len(printed) == 3
    for table in printed:
        assert table.count("\n") >= 3 and table in readme, table.splitlines()[0]
    # 6 deploy rows; 15 blocks of 20 fine-tuning episodes and the whole run; 5 pairs
    assert [t.count("\n") - 1 for t in printed] == [6, 16, 5]


def test_the_real_robot_pages_v5_table_is_the_committed_deploys() -> None:
    """docs/real-robot.md's short v5 table (success and mean length of each run) reads the
    same JSONs as docs/real/v5/README.md."""
    text = (ROOT / "docs" / "real-robot.md").read_text()
    d = ROOT / "docs" / "real" / "v5"

    def cell(name: str) -> str:
        s = json.loads((d / name).read_text())["summary"]
        return f"{s['successes']}/{s['episodes']}, {s['mean_length']:.2f}"

    for stage, label in [("before", "source checkpoint"),
                         ("after", "after 300 fine-tuning episodes (overhead SOI)")]:
        unit = " actions" if stage == "before" else ""  # the table's first entry says it
        cells = [cell(f"{stage}_evaluate_seeds0-19.json") + unit,
                 cell(f"{stage}_deploy_overhead.json"), cell(f"{stage}_deploy_perceiver.json")]
        assert f"| {label} | " + " | ".join(cells) + " |" in text, (label, cells)


def test_demo_rows_are_read_as_written() -> None:
    md = "\n".join(["## The main job: the demo", "| env | policy | s | l | r |",
                    "| --- | --- | --- | --- | --- |",
                    "| CubeBagClean-v5 | random | **0 %** [0, 16] | 200.0 | −0.25 |",
                    "## Results", "| CubeBagClean-v5 | oracle | 1 % [0, 1] | 1 | 1 |"])
    assert demo_rows(md) == [{"env": "CubeBagClean-v5", "policy": "random", "success": 0,
                              "ci": [0, 16], "length": "200.0", "reward": "−0.25"}]
    assert _number("−0.25") == -0.25 and _decimals("17546.7") == 1


@pytest.mark.slow
@pytest.mark.parametrize("env_id, policy", [("CubeBagClean-v5", "oracle"),
                                            ("CubeBagClean-v5", "random"),
                                            ("CubeBagObst-v5", "oracle")])
def test_the_committed_demo_output_is_what_the_demo_writes_today(env_id, policy,
                                                                  tmp_path) -> None:
    """Re-run one demo of the README (no video) and compare it with its committed output."""
    from davs.demo import run_demo

    run_demo(env_id, policy, episodes=20, seed=0, out_dir=str(tmp_path), video=False)
    got = json.loads((tmp_path / "episodes.json").read_text())
    want = json.loads(demo_file(env_id, policy).read_text())
    # every field, so that a key the demo gained (or lost) since the copy shows
    assert [(e["seed"], e["success"], e["length"]) for e in got["episodes"]] == \
        [(e["seed"], e["success"], e["length"]) for e in want["episodes"]]
    for g, w in zip(got["episodes"], want["episodes"], strict=True):
        assert g.keys() == w.keys()
        assert g == pytest.approx(w, rel=1e-9, abs=1e-9)
    assert got["summary"].keys() == want["summary"].keys()
    assert got["summary"]["success_rate"] == want["summary"]["success_rate"]


# ---- the README's shape, the licence and the citation

README_ORDER = ["Set-up", "The main job: the demo", "Results", "The manual",
                "Citing and licence"]


def test_the_readme_is_short_narrow_and_in_order() -> None:
    text = README.read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines (at most 200)"
    wide = [f"{no}: {len(line)}" for no, line in enumerate(lines, 1) if len(line) > 100]
    assert not wide, "README.md lines over 100 characters: " + ", ".join(wide)
    hs = headings(text)
    assert hs[0][1] == 1 and "![" in text[:text.index("## ")], "the title, then the picture"
    assert [t for _, level, t in hs if level == 2] == README_ORDER
    setup = section_text(text, "Set-up")
    assert re.search(r"default test run.*?\d+ min", setup, re.S), "say how long the tests take"


def test_licence_citation_and_bibtex_agree_with_the_package() -> None:
    import tomllib

    yaml = pytest.importorskip("yaml")  # PyYAML comes with Ray (the dev extras)
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert project["license"]["text"] == "MIT"
    licence = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert licence.startswith("MIT License") and "Copyright (c) 2026 the davs authors" in licence
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0" and cff["message"] and cff["title"]
    assert str(cff["version"]) == project["version"], "CITATION.cff's version is stale"
    assert cff["license"] == "MIT" and cff["authors"] == [{"name": "the davs authors"}]
    (paper,) = cff["references"]
    assert paper["title"] == "Interactive Perception for Deformable Object Manipulation"
    assert paper["year"] == 2024 and "2403.05177" in paper["url"]
    names = [f"{a['family-names']}, {a['given-names']}" for a in paper["authors"]]
    bib = re.search(r"```bibtex\n(.*?)```", README.read_text(encoding="utf-8"), re.S).group(1)
    assert "arXiv:2403.05177" in bib and "year    = {2024}" in bib and paper["title"] in bib
    author = re.sub(r"\s+", " ", re.search(r"author\s*=\s*\{(.*?)\},", bib, re.S).group(1))
    assert author.split(" and ") == names
