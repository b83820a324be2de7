"""What the repository shows its users speaks of the product: no issue numbers, development rounds or
commit ids as milestones, no paths outside the repository, in any tracked file name or text file.
History belongs to git and CHANGELOG.md; results and studies to docs/."""
from __future__ import annotations

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
TEXT_SUFFIXES = {".py", ".md", ".msg", ".yaml", ".yml", ".sh", ".toml", ".cfg", ".xml", ".txt", ".in", ""}
THIS = pathlib.Path(__file__).resolve()

# (what it is, pattern): each a kind of reference a user of the product cannot follow
FORBIDDEN = [
    ("an issue number", re.compile(r"\bissues? ?#?\d+", re.IGNORECASE)),
    ("a development round", re.compile(
        r"\b(fourth|fifth|sixth|seventh|eighth|ninth|tenth) (development )?round\b"
        r"|\b(fixed|measured|changed|added|new|before|until|since) (in )?this round\b"
        r"|\bsince the \w+ round\b", re.IGNORECASE)),
    ("a commit id as a milestone", re.compile(
        r"\b(until|since|after|before|at|in|commit) (?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b")),
    ("a path outside the repository", re.compile(r"\.\./shared\b")),
]
# the changelog may name a file by its former name, so users can find where it went
FORMER_NAMES = re.compile(r"(bench/issue15(_basis)?\.py|docs/issue15\.md)")
# ring and IRLS rounds are the protocol's own term: these phrases are about them
PROTOCOL_ROUND = re.compile(r"\b(ring|consensus|irls|token|update'?s?|leader'?s?) (\w+ ){0,3}round", re.IGNORECASE)


def tracked_files() -> list[pathlib.Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
        names = [n for n in out.decode().split("\0") if n]
    except (OSError, subprocess.CalledProcessError):     # an export without .git
        skip = {".git", ".venv", "build", "install", "log", "runs"}
        names = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                 if p.is_file() and not skip & set(p.relative_to(ROOT).parts)]
    return [ROOT / n for n in names if (ROOT / n).is_file() and not (ROOT / n).is_symlink()]


def findings(path: pathlib.Path, text: str) -> list[str]:
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        if path.name == "CHANGELOG.md":
            line = FORMER_NAMES.sub("", line)
        for what, pattern in FORBIDDEN:
            for match in pattern.finditer(line):
                if what == "a development round" and PROTOCOL_ROUND.search(line):
                    continue
                found.append(f"{path.relative_to(ROOT)}:{number}: {what}: {match.group(0)!r}")
    return found


def test_file_names_name_what_they_hold():
    bad = [str(p.relative_to(ROOT)) for p in tracked_files() if re.search(r"issue_?\d+", p.name, re.IGNORECASE)]
    assert not bad, bad


def test_no_history_or_outside_references_in_the_product():
    found = []
    for path in tracked_files():
        if path.suffix not in TEXT_SUFFIXES or path.resolve() == THIS:
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        found += findings(path, text)
    assert not found, "\n".join(found[:40]) + (f"\n... and {len(found) - 40} more" if len(found) > 40 else "")


@pytest.mark.parametrize("line, bad", [
    ("the position-aware map (issue 15)", True),
    ("Fixed this round: until 38b3191 the map was flat", True),
    ("see ../shared/reference/model.md", True),
    ("since the seventh round the fleet learns it", True),
    ("the leader's next round heals it", False),
    ("in an update's last round every robot sends the wider information", False),
    ("this round's information carries the history terms", False),
    ("the ring's first round is out", False),
    ("friction 0.05 at 1e-9 tolerance", False),
])
def test_the_check_tells_history_from_the_protocol(line, bad):
    assert bool(findings(ROOT / "x.md", line)) == bad
