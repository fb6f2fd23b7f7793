"""The docs are true to the code: every ``airgnn-mesh`` command and flag they name exists, every
``python -m`` / ``python deploy/...`` command and flag too, every repository path and
``airgnn_mesh.`` name they cite exists, and every relative link resolves to a tracked file (and
heading). Read from README.md, docs/*.md, docs/measurements/*.md and deploy/README.md."""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from airgnn_mesh.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(
    [ROOT / "README.md", ROOT / "deploy" / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "docs").glob("*/*.md")]
)
PAGES = [p for p in PAGES if "docs/reproduce/" not in p.as_posix()]  # generated (REPORT.md): links only
GENERATED = sorted((ROOT / "docs" / "reproduce").rglob("*.md"))
TOP = ("airgnn_mesh/", "node_agent/", "channel_emulator/", "tests/", "deploy/", "docs/", "examples/")


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


@functools.cache
def tracked() -> frozenset[str]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    return frozenset(out.splitlines())


def _exists(path: str) -> bool:
    """A tracked file, or a folder holding one."""
    path = path.rstrip("/")
    return path in tracked() or any(f.startswith(path + "/") for f in tracked())


# ---- code in a page ----------------------------------------------------------------------------
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
INLINE = re.compile(r"`([^`\n]+(?:\n[^`\n]+)*)`")  # may wrap over lines, not over a blank one


def code_texts(text: str) -> list[str]:
    """Fenced blocks, inline code spans and indented command lines of a page."""
    blocks = FENCE.findall(text)
    prose = FENCE.sub("", text)
    spans = [s.replace("\n", " ") for s in INLINE.findall(prose)]
    indented = [ln.strip() for ln in prose.splitlines() if ln.startswith("    ") and ln.strip()]
    return blocks + spans + indented


def command_lines(text: str, head: str) -> list[str]:
    """The rest of every command line starting with ``head`` in the page's code, up to a comment."""
    found = []
    for code in code_texts(text):
        code = code.replace("\\\n", " ")
        for line in code.splitlines():
            for m in re.finditer(rf"(?:^|[\s/(`$]){re.escape(head)}(?=\s|$)(.*)", line):
                found.append(re.split(r"\s#|;|&&", m.group(1))[0])
    return found


def _subparsers(parser: argparse.ArgumentParser) -> dict | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return None


def check_cli_command(rest: str) -> list[str]:
    """What is wrong with ``airgnn-mesh <rest>``: an unknown subcommand or flag."""
    parser, path, problems = build_parser(), ["airgnn-mesh"], []
    tokens = rest.split()
    i = 0
    while i < len(tokens) and (choices := _subparsers(parser)) is not None:
        tok = tokens[i]
        if not re.fullmatch(r"[a-z][a-z-]*", tok):
            break
        if tok not in choices:
            return [f"'{' '.join(path)} {tok}': no such command (have {sorted(choices)})"]
        parser, i = choices[tok], i + 1
        path.append(tok)
    for tok in tokens[i:]:
        flag = re.match(r"\[?(--[a-z][a-z0-9-]*)", tok)
        if flag and flag.group(1) not in parser._option_string_actions:
            problems.append(f"'{' '.join(path)}' has no flag {flag.group(1)}")
    return problems


@functools.cache
def help_text(argv: tuple[str, ...]) -> str:
    proc = subprocess.run([sys.executable, *argv, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{' '.join(argv)} --help failed: {proc.stderr[-500:]}"
    return proc.stdout


def check_python_command(rest: str) -> list[str]:
    """What is wrong with ``python <rest>`` (``-m MODULE`` or ``deploy/SCRIPT.py``)."""
    tokens = rest.split()
    if tokens[:1] == ["-m"] and len(tokens) > 1:
        module, argv = tokens[1], ("-m", tokens[1])
        if module in ("pytest", "pip") or not module.startswith(("airgnn_mesh", "node_agent", "channel_emulator")):
            return []
        if importlib.util.find_spec(module) is None:
            return [f"python -m {module}: no such module"]
        args = tokens[2:]
    elif tokens and tokens[0].startswith("deploy/") and tokens[0].endswith(".py"):
        if not _exists(tokens[0]):
            return [f"python {tokens[0]}: no such script"]
        argv, args = (tokens[0],), tokens[1:]
    else:
        return []
    if not args:
        return []
    if argv[-1] == "airgnn_mesh.experiments.readme_table":  # positional only
        return []
    text = help_text(argv)
    return [
        f"python {' '.join(argv)} has no flag {m.group(1)}"
        for tok in args
        if (m := re.match(r"\[?(--[a-z][a-z0-9-]*)", tok)) and m.group(1) not in text
    ]


# ---- names in a page ---------------------------------------------------------------------------
PATH = re.compile(r"^(?:\.\./)?((?:" + "|".join(re.escape(t) for t in TOP) + r")[\w./-]*?)(?:::(\w+))?$")


def check_path(span: str) -> list[str]:
    m = PATH.match(span.strip())
    if not m or "{" in span or "<" in span or "*" in span:
        return []
    path, test_name = m.group(1), m.group(2)
    if not _exists(path):
        return [f"`{span}`: no such tracked file or folder"]
    if test_name and f"def {test_name}(" not in (ROOT / path).read_text():
        return [f"`{span}`: {path} has no {test_name}"]
    return []


def check_dotted(span: str) -> list[str]:
    """``airgnn_mesh.x.y[.attr...]`` (optionally called): the longest importable module, then
    attributes."""
    m = re.fullmatch(r"((?:airgnn_mesh|node_agent|channel_emulator)(?:\.\w+)*)(?:\(.*\))?", span.strip())
    if not m:
        return []
    parts = m.group(1).split(".")
    for cut in range(len(parts), 0, -1):
        name = ".".join(parts[:cut])
        try:
            if importlib.util.find_spec(name) is None:
                continue
        except ModuleNotFoundError:
            continue
        obj = importlib.import_module(name)
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return [f"`{span}`: {name} has no {'.'.join(parts[cut:])}"]
            obj = getattr(obj, attr)
        return []
    return [f"`{span}`: no such module"]


# ---- links -------------------------------------------------------------------------------------
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text())
    return {slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.*)$", text, re.M)}


def check_links(page: Path, text: str | None = None) -> list[str]:
    """Every relative link of ``page`` (its text, or ``text`` read as if it were the page)."""
    problems = []
    for target in LINK.findall(FENCE.sub("", page.read_text() if text is None else text)):
        if re.match(r"[a-z]+:", target):
            continue  # http(s), mailto
        file_part, _, anchor = target.partition("#")
        dest = (page.parent / file_part).resolve() if file_part else page
        try:
            rel = dest.relative_to(ROOT).as_posix()
        except ValueError:
            problems.append(f"{_rel(page)}: link {target} leaves the repository")
            continue
        if not _exists(rel):
            problems.append(f"{_rel(page)}: link {target}: {rel} is not a tracked file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{_rel(page)}: link {target}: no heading #{anchor} in {rel}")
    return problems


# ---- the tests ---------------------------------------------------------------------------------
@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_every_airgnn_mesh_command_and_flag_exists(page):
    text = page.read_text()
    problems = [p for rest in command_lines(text, "airgnn-mesh") for p in check_cli_command(rest)]
    assert not problems, f"{_rel(page)}:\n" + "\n".join(sorted(set(problems)))


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_every_python_entry_point_and_flag_exists(page):
    text = page.read_text()
    problems = [p for rest in command_lines(text, "python") for p in check_python_command(rest)]
    assert not problems, f"{_rel(page)}:\n" + "\n".join(sorted(set(problems)))


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_every_cited_path_and_module_exists(page):
    spans = [s for s in code_texts(page.read_text()) if "\n" not in s]
    problems = [p for s in spans for p in check_path(s) + check_dotted(s)]
    assert not problems, f"{_rel(page)}:\n" + "\n".join(sorted(set(problems)))


ENTRY_POINTS = (
    ("-m", "node_agent"),
    ("-m", "channel_emulator"),
    ("-m", "airgnn_mesh.mesh.transport.serve_weights"),
    ("-m", "airgnn_mesh.chaos.faulty_node"),
    ("deploy/dead_nodes_run.py",),
    ("deploy/dead_nodes_mesh.py",),
    ("deploy/zenoh_figures.py",),
)
FOREIGN = re.compile(r"\b(ray start|openssl|pip install|pytest|strace|git )")  # other tools' flags


@functools.cache
def every_flag() -> frozenset[str]:
    """The flags of every ``airgnn-mesh`` command and of the project's other entry points."""
    flags: set[str] = set()

    def walk(parser: argparse.ArgumentParser) -> None:
        flags.update(parser._option_string_actions)
        for sub in (_subparsers(parser) or {}).values():
            walk(sub)

    walk(build_parser())
    for argv in ENTRY_POINTS:
        flags.update(re.findall(r"--[a-z][a-z0-9-]*", help_text(argv)))
    return frozenset(flags)


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_every_flag_named_in_prose_exists_somewhere(page):
    """A flag named anywhere in a page's code (``--rx-timeout``, ``--set``) is a flag of one of the
    project's commands, so a renamed or removed flag cannot linger in the docs."""
    problems = set()
    for code in code_texts(page.read_text()):
        for line in code.splitlines():
            if FOREIGN.search(line):
                continue
            problems.update(f for f in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", line) if f not in every_flag())
    assert not problems, f"{_rel(page)} names flags no command has: {sorted(problems)}"


@pytest.mark.parametrize("page", PAGES + GENERATED, ids=_rel)
def test_every_relative_link_resolves_to_a_tracked_file(page):
    problems = check_links(page)
    assert not problems, "\n".join(problems)


def test_every_measurement_is_linked_from_where_it_is_used():
    """docs/measurements/ holds one file per measurement; each is linked from a page other than itself."""
    targets: dict[str, set[str]] = {}
    for page in PAGES:
        for target in LINK.findall(FENCE.sub("", page.read_text())):
            dest = (page.parent / target.partition("#")[0]).resolve()
            if dest.is_relative_to(ROOT):
                targets.setdefault(dest.relative_to(ROOT).as_posix(), set()).add(_rel(page))
    files = sorted(f for f in tracked() if f.startswith("docs/measurements/"))
    assert files, "no measurement files"
    orphans = [f for f in files if not targets.get(f, set()) - {f}]
    assert not orphans, f"measurements linked from no page: {orphans}"


def test_no_tracked_file_points_outside_the_repository():
    """The notes the project grew from are not in the repository; what the code relies on is in
    docs/ (design.md, zenoh.md)."""
    # the names of those notes and of the folder they sat in, spelled so that this file does not match
    outside = re.compile(
        "|".join(("DESIGN" + r"\.md", "ZENOH-" + "NOTES", "STYLE" + r"\.md", r"\.\./shared", "/wo" + "rk/"))
    )
    hits = []
    for name in sorted(tracked()):
        path = ROOT / name
        if not path.is_file() or path.suffix in (".png", ".gif", ".npz"):
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        hits += [f"{name}:{i}: {ln.strip()}" for i, ln in enumerate(text.splitlines(), 1) if outside.search(ln)]
    assert not hits, "\n".join(hits)


def test_the_checkers_catch_what_they_look_for():
    """Each checker fails on a wrong name (so a passing page means something)."""
    assert check_cli_command("mesh up --run R") == []
    assert check_cli_command("mesh upp --run R")[0].startswith("'airgnn-mesh mesh upp'")
    assert check_cli_command("train --no-such-flag")[0] == "'airgnn-mesh train' has no flag --no-such-flag"
    assert check_cli_command("reproduce [FIGURE ...|all] [--scale quick] --out DIR") == []
    assert check_path("airgnn_mesh/channel.py") == [] and check_path("airgnn_mesh/nothing.py")
    assert check_path("tests/test_docs.py::test_no_such_test")
    assert check_dotted("airgnn_mesh.channel.round_rng") == [] and check_dotted("airgnn_mesh.channel.nothing")
    assert slug("Channel conventions (defined once, in `airgnn_mesh/channel.py`)") == (
        "channel-conventions-defined-once-in-airgnn_meshchannelpy"
    )
    page = ROOT / "docs" / "_probe.md"  # links resolved as from docs/, nothing written
    assert check_links(page, "[a](design.md) [b](nothing.md) [c](design.md#no-such-heading)") == [
        "docs/_probe.md: link nothing.md: docs/nothing.md is not a tracked file",
        "docs/_probe.md: link design.md#no-such-heading: no heading #no-such-heading in docs/design.md",
    ]
