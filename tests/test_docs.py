"""The manual stays true to the code (issue 21): every fenced ``davs …`` command in README.md
and docs/*.md parses with the real CLI parser, and every relative link in them and in
CHANGELOG.md resolves.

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
