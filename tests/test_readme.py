"""README.md is the front page: short, its commands table is `noe --help`'s, its results table's numbers
stand in the docs, its links resolve, its command lines parse, and its zenoh client plans against `noe serve`.

Each check is a function of the README's text, so the tests at the end can show that it fails on a
broken copy.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
MAX_LINES = 200
NUMBER = re.compile(r"\d+(?:,\d{3})*(?:\.\d+)?")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
README_ENDPOINT = "tcp/127.0.0.1:7447"


def build_parser() -> argparse.ArgumentParser:
    """The parser of this checkout's ``noe.py``."""
    spec = importlib.util.spec_from_file_location("noe_cli_under_test", REPO / "noe.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.build_parser()


def parser_commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> set[str]:
    """Every runnable command, nested ones as ``terrain import``: the leaves of the sub-parser tree."""
    subparsers = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subparsers:
        return {" ".join(prefix)}
    return set().union(*(parser_commands(sub, (*prefix, name)) for name, sub in subparsers[0].choices.items()))


def section(text: str, title: str) -> str:
    """The body of the ``## title...`` section."""
    match = re.search(rf"^## {re.escape(title)}.*?$(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert match, f"README has no section '## {title}'"
    return match.group(1)


def table_rows(body: str) -> list[list[str]]:
    """The cells of the first markdown table in ``body``, header and separator left out."""
    lines = body.split("\n")
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
    return rows


def table_commands(text: str) -> set[str]:
    """The commands of README's commands table: its first column, each `` `noe ...` ``."""
    commands = set()
    for cells in table_rows(section(text, "Commands")):
        match = re.fullmatch(r"`noe ([a-z][a-z -]*)`", cells[0])
        assert match, f"the commands table's first column must be one `noe COMMAND`, got {cells[0]!r}"
        commands.add(match.group(1))
    return commands


def doc_sources() -> dict[str, str]:
    """Where README's numbers must stand: docs/*.md and docs/results/**/*.md."""
    paths = sorted((REPO / "docs").glob("*.md")) + sorted((REPO / "docs" / "results").rglob("*.md"))
    return {str(p.relative_to(REPO)): p.read_text() for p in paths}


def unsourced_rows(text: str, sources: dict[str, str]) -> list[str]:
    """Rows of README's results table whose numbers do not all stand, the same, on one line of the docs."""
    lines = [Counter(NUMBER.findall(line)) for source in sources.values() for line in source.split("\n")]
    missing = []
    for cells in table_rows(section(text, "Results")):
        wanted = Counter(NUMBER.findall(" ".join(cells)))
        if not any(not wanted - line for line in lines):
            missing.append(" | ".join(cells))
    return missing


def unsourced_numbers(text: str, sources: dict[str, str]) -> list[str]:
    """Numbers of README's prose (code blocks aside) that stand nowhere in the docs, as written."""
    known = set(NUMBER.findall(" ".join(sources.values())))
    prose = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    return sorted(set(NUMBER.findall(prose)) - known)


def github_anchor(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.M | re.S)
    return {github_anchor(m.group(1)) for m in re.finditer(r"^#+ (.+)$", text, re.M)}


def broken_links(text: str, page: Path) -> list[str]:
    """Relative links in ``text`` (the text of ``page``) to a file that does not exist or an anchor it lacks."""
    broken = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        path = page.parent / file if file else page
        if not path.exists():
            broken.append(target)
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            broken.append(target)
    return broken


def code_blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", text, re.M | re.S)


def command_lines(text: str) -> list[str]:
    """The ``noe ...`` lines of README's bash blocks, comments dropped."""
    lines = (line.split("#")[0].strip() for block in code_blocks(text, "bash") for line in block.split("\n"))
    return [line for line in lines if line.startswith("noe ")]


def unparsed_lines(lines: Iterable[str], parser: argparse.ArgumentParser) -> list[str]:
    """The command lines ``noe``'s parser refuses (an unknown command or flag, a missing argument)."""
    refused = []
    for line in lines:
        try:
            parser.parse_args(shlex.split(line)[1:])
        except SystemExit:
            refused.append(line)
    return refused


def readme_problems(text: str, parser: argparse.ArgumentParser, sources: dict[str, str]) -> list[str]:
    """Everything this module checks without a server, as one list (empty: the README is right)."""
    problems = []
    lines = text.count("\n") + (not text.endswith("\n"))
    if lines > MAX_LINES:
        problems.append(f"README has {lines} lines, more than {MAX_LINES}")
    listed, real = table_commands(text), parser_commands(parser)
    if listed != real:
        problems.append(f"commands table vs noe --help: only in README {sorted(listed - real)}, "
                        f"only in noe {sorted(real - listed)}")
    problems += [f"results row not in the docs: {row}" for row in unsourced_rows(text, sources)]
    problems += [f"number in no docs page: {n}" for n in unsourced_numbers(text, sources)]
    problems += [f"broken link: {link}" for link in broken_links(text, README)]
    problems += [f"noe refuses: {line}" for line in unparsed_lines(command_lines(text), parser)]
    return problems


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    return build_parser()


def test_set_up_commands_come_first() -> None:
    """CI runs `make test` through .ci/run: README's first block says so, `make demo` beside it."""
    lines = README.read_text().split("\n")
    assert lines[0].startswith("# noe")
    first_block = code_blocks(README.read_text(), "bash")[0]
    assert README.read_text().index(first_block) < README.read_text().index("\n## ")
    assert [line.split()[:2] for line in first_block.strip().split("\n")] == [["make", "demo"], ["make", "test"]]


def test_readme_has_no_problem(parser: argparse.ArgumentParser) -> None:
    assert readme_problems(README.read_text(), parser, doc_sources()) == []


def test_the_docs_links_resolve() -> None:
    """The pages README links to link on correctly too (the study and performance moved out of README)."""
    broken = {str(p.relative_to(REPO)): broken_links(p.read_text(), p)
              for p in [*sorted((REPO / "docs").glob("*.md")), REPO / "models" / "checkpoints" / "MODEL_CARD.md"]}
    assert {page: links for page, links in broken.items() if links} == {}


def break_readme(text: str, how: str) -> str:
    """A copy of README broken in one way."""
    if how == "too long":
        return text + "more\n" * (MAX_LINES + 1 - text.count("\n"))
    if how == "a command missing":
        return re.sub(r"^\| `noe ship-checkpoint` \|.*\n", "", text, count=1, flags=re.M)
    if how == "a command that does not exist":
        return text.replace("| `noe demo` |", "| `noe fly` | fly |  |\n| `noe demo` |", 1)
    if how == "a number changed":
        return text.replace("| 27.986 |", "| 27.968 |", 1)
    if how == "a number in the prose changed":
        return text.replace("12.9 to 17.6 %", "12.9 to 17.63 %", 1)
    if how == "a broken link":
        return text.replace("(docs/study.md)", "(docs/no-such-page.md)", 1)
    if how == "a flag that does not exist":
        return text.replace("--time-s 10", "--time-limit 10", 1)
    raise ValueError(how)


@pytest.mark.parametrize(("how", "caught_as"), [
    ("too long", "README has"), ("a command missing", "commands table"),
    ("a command that does not exist", "commands table"), ("a number changed", "results row"),
    ("a number in the prose changed", "number in no docs page"), ("a broken link", "broken link"),
    ("a flag that does not exist", "noe refuses")])
def test_a_broken_copy_fails(parser: argparse.ArgumentParser, how: str, caught_as: str) -> None:
    text = README.read_text()
    broken = break_readme(text, how)
    assert broken != text, f"the README no longer has what '{how}' breaks"
    assert [p for p in readme_problems(broken, parser, doc_sources()) if p.startswith(caught_as)]


def _wait_for(lines: list[str], text: str, process: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and process.poll() is None:
        if any(text in line for line in lines):
            return
        time.sleep(0.2)
    raise AssertionError(f"no {text!r} from noe serve:\n{''.join(lines)}")


def test_the_zenoh_client_plans_against_noe_serve(free_port: Callable[[], int]) -> None:
    """README's client, as printed, against `noe serve` as a user starts it (embedded terrain, shipped
    policies), only on free ports."""
    client = code_blocks(README.read_text(), "python")[0]
    assert README_ENDPOINT in client
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
    process = subprocess.Popen(
        [sys.executable, str(REPO / "noe.py"), "serve", "--listen", endpoint, "--http-port", str(free_port()),
         "--render-workers", "1", "--expert-workers", "1", "--policy-workers", "1"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(process.stderr.readline, "")), daemon=True).start()
    try:
        _wait_for(lines, "noe serve: ready", process, 300)
        run = subprocess.run([sys.executable, "-c", client.replace(README_ENDPOINT, endpoint)],
                             capture_output=True, text=True, timeout=180, env=env)
        assert run.returncode == 0, run.stderr
        assert re.fullmatch(r"feasible True: \d+\.\d m long, \d+\.\d m above the terrain on average\n", run.stdout), \
            run.stdout
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=60) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
