"""Comments and docstrings read as prose: no words stranded by re-wrapping, no `(value  # comment`.

Two patterns that re-wrapping (a formatter or a hand edit at a narrower width) leaves behind:

- a line of one or two words in the middle of a paragraph of a docstring or a comment block (a
  line of 1-2 words between two non-empty lines of the same paragraph: same indentation, the next
  line not a new list item, the short line not a lead-in ending in ":");
- an over-long trailing comment that the formatter moved inside parentheses,
  `x = (\\n    None  # what x is\\n)`, or after the parentheses it then wrapped a one-line value
  in, `x = (\\n    None\\n)  # what x is`, instead of a comment line above the field.

`python tests/test_comment_style.py` prints every hit of the repository.
"""

from __future__ import annotations

import ast
import io
import re
import sys
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agent", "world", "protocol", "deploy", "tests")
# a line that starts a list item: "- ", "* ", "1. ", "(a) "
_ITEM = re.compile(r"^(?:[-*+•] |\d+[.)] |\([a-z0-9]\) )")
# line ending in "(", then one expression with a trailing comment, then ")"
_OPEN = re.compile(r"[=(\[{,]\s*\($|=\s*\($")
_VALUE_COMMENT = re.compile(r"^\s*[^\s#,][^#]*?[^,\s]\s+#\s|^\s*[^\s#,]\s+#\s")
_CLOSE = re.compile(r"^\s*\)")
# a one-line value (no comment of its own, not a list of items), then ")  # comment"
_LONE_VALUE = re.compile(r"^\s*[^\s#,)][^#]*?[^,\s(]\s*$|^\s*[^\s#,()]\s*$")
_CLOSE_COMMENT = re.compile(r"^\s*\)\s+#\s")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def stranded_lines(lines: list[str]) -> list[int]:
    """Indices of the lines of 1-2 words in the middle of a paragraph (one docstring or comment
    block)."""
    hits = []
    for i in range(1, len(lines) - 1):
        prev, line, nxt = lines[i - 1], lines[i], lines[i + 1]
        words = line.split()
        if not 1 <= len(words) <= 2 or not prev.strip() or not nxt.strip():
            continue
        if _indent(nxt) != _indent(line) or _indent(prev) > _indent(line):
            continue  # a table, a code sample, a list item's continuation
        if _ITEM.match(nxt.lstrip()) or line.rstrip().endswith(":"):
            continue  # the end of a list item, or a lead-in
        if line.lstrip().startswith((">>>", "```", "$ ", "|", '"', "[", "{")):
            continue  # code, data or a table row
        hits.append(i)
    return hits


def _strings(tree: ast.AST) -> tuple[list[tuple[int, list[str]]], set[int]]:
    """In one walk: (first line number, lines) of every string statement (docstrings and attribute
    docstrings), and the rows inside a multi-line string constant (a hand-built example is text,
    not code)."""
    docstrings, rows = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            rows.update(range(node.lineno + 1, (node.end_lineno or node.lineno) + 1))
        elif (
            isinstance(node, ast.Expr)
            and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)
        ):
            # the first line follows the quotes; the others keep the source indentation
            docstrings.append((node.lineno, node.value.value.splitlines()))
    return docstrings, rows


def _comment_blocks(source: str) -> list[tuple[int, list[str]]]:
    """(first line number, texts) of runs of full-line comments at one column."""
    blocks: list[tuple[int, list[str]]] = []
    last_row, last_col = -2, -1
    tokens = tokenize.generate_tokens(io.StringIO(source).readline)
    for tok in tokens:
        if tok.type != tokenize.COMMENT or tok.line[: tok.start[1]].strip():
            continue
        row, col = tok.start
        text = tok.string[1:]
        text = text[1:] if text.startswith(" ") else text
        if row == last_row + 1 and col == last_col and blocks:
            blocks[-1][1].append(text)
        else:
            blocks.append((row, [text]))
        last_row, last_col = row, col
    return blocks


def value_comments(lines: list[str]) -> list[int]:
    """Indices of `value  # comment` lines wrapped in parentheses of their own."""
    return [
        i
        for i in range(1, len(lines) - 1)
        if _OPEN.search(lines[i - 1].rstrip())
        and _VALUE_COMMENT.match(lines[i])
        and _CLOSE.match(lines[i + 1])
    ]


def comments_after_wrapped_values(lines: list[str]) -> list[int]:
    """Indices of `)  # comment` lines closing parentheses that wrap a one-line value."""
    return [
        i
        for i in range(2, len(lines))
        if lines[i - 2].rstrip().endswith("(")
        and _LONE_VALUE.match(lines[i - 1])
        and _CLOSE_COMMENT.match(lines[i])
    ]


def problems(source: str, name: str = "<source>") -> list[str]:
    """Every stranded line and every `(value  # comment` of one Python source, as
    `name:line: ...` strings."""
    found = []
    docstrings, in_strings = _strings(ast.parse(source))
    for first, lines in docstrings + _comment_blocks(source):
        found += [
            f"{name}:{first + i}: stranded {lines[i].strip()!r}" for i in stranded_lines(lines)
        ]
    source_lines = source.splitlines()
    found += [
        f"{name}:{i + 1}: value and comment in parentheses: {source_lines[i].strip()!r}"
        for i in value_comments(source_lines)
        if i + 1 not in in_strings
    ]
    found += [
        f"{name}:{i + 1}: comment after a value wrapped in parentheses: "
        f"{source_lines[i - 1].strip()!r}"
        for i in comments_after_wrapped_values(source_lines)
        if i + 1 not in in_strings
    ]
    return found


def repository_problems() -> list[str]:
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            found += problems(path.read_text(encoding="utf-8"), str(path.relative_to(ROOT)))
    return found


BAD = '''
def f():
    """The filter keeps the particles that explain the view, and resamples when the
    effective
    sample size falls below half of them.
    """
    # the floor mixes a uniform term into the likelihood, so that one misidentification
    # cannot
    # kill a particle
    limit: float = (
        0.02  # mixes a uniform floor into p_l
    )
    events = (
        Counter()
    )  # step-level counters
    return limit, events
'''

GOOD = '''
def f():
    """The filter keeps the particles that explain the view.

    Args:
        view: the camera frame.
    Returns:
        the weights.

    - one
    - two
    """
    # The floor mixes a uniform term into the likelihood, so that one misidentification
    # cannot kill a particle.
    # mixes a uniform floor into p_l
    limit: float = 0.02
    pair = (
        1,  # first
        2,
    )
    call(
        1,
        2,
    )  # arguments of several lines: a comment after them is fine
    return limit, pair
'''


def test_check_finds_a_hand_built_bad_example():
    found = problems(BAD)
    assert len(found) == 4, found
    assert "stranded 'effective'" in found[0]
    assert "stranded 'cannot'" in found[1]
    assert "value and comment in parentheses" in found[2]
    assert "comment after a value wrapped in parentheses: 'Counter()'" in found[3]


def test_check_passes_prose_lists_and_tuples():
    assert problems(GOOD) == []


def test_repository_comments_read_as_prose():
    found = repository_problems()
    assert not found, "\n".join(found)


if __name__ == "__main__":
    hits = repository_problems()
    print("\n".join(hits))
    print(f"{len(hits)} hits", file=sys.stderr)
