"""The repository stands on its own: no tracked text file points outside the clone.

A clone has nothing beside it. Code, tests, docs and configuration therefore must not name

- an absolute path of a developer machine (``/work/…``, ``/root/…``, ``/home/…``, a hard-coded ``/tmp/…`` data
  path; tests use ``tmp_path``, code ``tempfile``),
- material that lived next to the working copy during development (a ``shared`` sibling folder, its
  ``seed``/``spec``/``reference`` subfolders, the thesis text file by name, a design or spec document that is
  not in the repository and its section numbers such as "spec §4" or "DESIGN §2"),
- an internal tracker number ("issue 12", "issue #3", "issues 5-6").

The thesis is cited bibliographically instead (``docs/references.md``: "[P6] §6.1", "[P3] Table 3.1"), PX4 by
module and parameter names. Links to upstream trackers are fine as URLs (``https://github.com/PX4/…/issues/123``
contains ``issues/123``, which the tracker pattern does not match), and so is the word "issue" without a number.

Scanned: every file ``git ls-files`` lists, except binary files, the generated MAVLink dialect (``uwbproto/dialect``:
XML definitions from upstream and the module generated from them) and this file (it spells the patterns out).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: (what it is, pattern). Kept narrow: each one matches only the thing named, not ordinary prose.
PATTERNS: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("absolute path of a developer machine", re.compile(r"(?<![\w.~-])/(?:work|root|home)/")),
    ("hard-coded /tmp path", re.compile(r"(?<![\w.~-])/tmp/")),
    ("the shared folder beside the clone", re.compile(r"\.\./shared\b|\bshared/(?:seed|spec|reference)\b")),
    ("the thesis text file by name", re.compile(r"000_699518a6bf014dcc")),
    ("a design/spec document not in the repository",
     re.compile(r"\b(?:DESIGN|style)\.md\b|\bspec/(?:estimation|failsafe|trajectory)\.md\b")),
    ("a reference brief not in the repository",
     re.compile(r"\b(?:px4-mavlink|px4-v1\.16-sih-(?:behaviour|wire|params)|estimation-firmware-zenoh|layout-sketch)"
                r"\.(?:md|tsv)\b")),
    ("a section of a document not in the repository", re.compile(r"\b(?:spec|DESIGN|style)(?:'s)?\s*§")),
    ("an internal tracker number", re.compile(r"(?<![/\w])issues?(?:\s+#?|\s*#)\d+", re.IGNORECASE)),
    ("a line of the thesis' plain-text copy (cite part and section)", re.compile(r"\bL\d{4,5}\b")),
)

#: Generated or upstream files (MAVLink XML definitions and the module pymavlink generates from them).
EXCLUDED_PREFIXES = ("uwbproto/dialect/",)
THIS_FILE = Path(__file__).resolve().relative_to(ROOT).as_posix()


def _tracked_text_files() -> list[tuple[str, str]]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    files: list[tuple[str, str]] = []
    for rel in sorted(p for p in out.decode().split("\0") if p):
        if rel == THIS_FILE or rel.startswith(EXCLUDED_PREFIXES):
            continue
        path = ROOT / rel
        if not path.is_file():  # deleted in the work tree, not yet committed
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            files.append((rel, data.decode("utf-8")))
        except UnicodeDecodeError:
            continue
    return files


def find_hits(files: list[tuple[str, str]]) -> list[str]:
    """``path:line: what: text`` for every pattern hit in ``files`` (pairs of repo-relative path and text)."""
    hits: list[str] = []
    for rel, text in files:
        for lineno, line in enumerate(text.splitlines(), start=1):
            for what, pattern in PATTERNS:
                if pattern.search(line):
                    hits.append(f"{rel}:{lineno}: {what}: {line.strip()[:120]}")
    return hits


@pytest.fixture(scope="module")
def tracked_files() -> list[tuple[str, str]]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.fail("the self-containment check needs git and a git checkout (it scans `git ls-files`)")
    return _tracked_text_files()


def test_the_scan_sees_the_whole_tree(tracked_files: list[tuple[str, str]]) -> None:
    names = {rel for rel, _ in tracked_files}
    assert {"README.md", "CONTRIBUTING.md", "pyproject.toml", "docs/references.md"} <= names
    assert any(n.startswith("companion/") and n.endswith(".py") for n in names)
    assert any(n.startswith("firmware_port/") and n.endswith(".c") for n in names)
    assert not any(n.startswith(EXCLUDED_PREFIXES) for n in names)
    assert len(tracked_files) > 200


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("see /work/main/README.md", "absolute path of a developer machine"),
        ("Path('/home/alice/data.csv')", "absolute path of a developer machine"),
        ("out = '/tmp/run.jsonl'", "hard-coded /tmp path"),
        ("read ../shared/seed/x.txt", "the shared folder beside the clone"),
        ("from the spec (spec/failsafe.md)", "a design/spec document not in the repository"),
        ("rules (px4-mavlink.md §6)", "a reference brief not in the repository"),
        ("(``px4-v1.16-sih-wire.md``: 48.94 Hz)", "a reference brief not in the repository"),
        ("the gate (spec §4.6)", "a section of a document not in the repository"),
        ("DESIGN §2 says so", "a section of a document not in the repository"),
        ("as in style §8 item 10", "a section of a document not in the repository"),
        ("fixed in issue 12", "an internal tracker number"),
        ("see Issue #3", "an internal tracker number"),
        ("issues 5-6 asked for it", "an internal tracker number"),
        ("the hover bound (L11270-L11284)", "a line of the thesis' plain-text copy (cite part and section)"),
    ],
)
def test_each_pattern_catches_its_case(line: str, expected: str) -> None:
    hits = find_hits([("x.py", line)])
    assert len(hits) == 1 and hits[0].split(": ")[1] == expected, hits


@pytest.mark.parametrize(
    "line",
    [
        "https://github.com/PX4/PX4-Autopilot/issues/21345",       # an upstream tracker, as a URL
        "an issue with the clock",                                   # the word without a number
        "[P6] §6.1 and [P3] Table 3.1",                              # thesis citations
        "L1 and L2 norms, Lx = 3",                                   # not a thesis line number
        "the MAVLink spec: MAV_CMD_DO_SET_MODE",                     # 'spec' without a section sign
        "sitl/mavlink/data/px4_v1_16_params.tsv",                    # a relative path in the repository
        "the host shared library (ctypes)",                          # 'shared' as an ordinary word
        "a code style: ruff, line length 125",                      # 'style' without a section sign
        "tmp_path / 'run.jsonl'",
    ],
)
def test_legitimate_text_is_not_flagged(line: str) -> None:
    assert find_hits([("x.md", line)]) == []


def test_no_tracked_file_points_outside_the_repository(tracked_files: list[tuple[str, str]]) -> None:
    hits = find_hits(tracked_files)
    assert not hits, f"{len(hits)} reference(s) to things outside the repository:\n" + "\n".join(hits)
