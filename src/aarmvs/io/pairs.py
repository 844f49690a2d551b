"""MVSNet view-selection files (``pair.txt``).

Format::

    N                                   number of reference views that follow
    ref_id                              then, N times: a reference view id
    n src_1 score_1 ... src_n score_n   and its n source views, best first

Blank lines are ignored; errors name the file and the (1-based) line number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_write_text

Pairs = dict[int, list[tuple[int, float]]]


@dataclass(frozen=True)
class PairFile:
    """A parsed pair file: the pairs and, per reference view, the line numbers of its two lines."""

    path: Path
    pairs: Pairs
    ref_lines: dict[int, int]
    source_lines: dict[int, int]


def read_pairs(path: str | Path) -> Pairs:
    """Reads a pair file: ``{ref_id: [(src_id, score), ...]}`` in file order."""
    return read_pair_file(path).pairs


def read_pair_file(path: str | Path) -> PairFile:
    """Reads a pair file and keeps the line numbers (for error messages about its contents)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise file_error(path, f"cannot read pair file ({error})") from None
    lines = [(number, line.split()) for number, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if not lines:
        raise file_error(path, "empty pair file (expected a view count on line 1)")
    first_number, first_tokens = lines[0]
    count = _integer(first_tokens, path, first_number, "the number of views")
    if len(lines) - 1 != 2 * count:
        raise file_error(
            path, f"line {first_number} says {count} views, which needs {2 * count} more lines, found {len(lines) - 1}"
        )
    pairs: Pairs = {}
    ref_lines: dict[int, int] = {}
    source_lines: dict[int, int] = {}
    for k in range(count):
        ref_number, ref_tokens = lines[1 + 2 * k]
        src_number, src_tokens = lines[2 + 2 * k]
        ref = _integer(ref_tokens, path, ref_number, "a reference view id")
        if ref in pairs:
            raise file_error(path, f"line {ref_number}: view {ref} is listed twice (first on line {ref_lines[ref]})")
        pairs[ref] = _sources(src_tokens, ref, path, src_number)
        ref_lines[ref], source_lines[ref] = ref_number, src_number
    return PairFile(path, pairs, ref_lines, source_lines)


def write_pairs(path: str | Path, pairs: Pairs) -> None:
    """Writes a pair file atomically (reference views in the given order)."""
    out = [str(len(pairs))]
    for ref, sources in pairs.items():
        out.append(str(int(ref)))
        items = [str(len(sources))]
        for src, score in sources:
            if int(src) == int(ref):
                raise ValueError(f"view {ref} cannot be its own source")
            items += [str(int(src)), repr(float(score))]
        out.append(" ".join(items))
    atomic_write_text(path, "\n".join(out) + "\n")


def _integer(tokens: list[str], path: Path, line: int, what: str) -> int:
    if len(tokens) != 1:
        raise file_error(path, f"line {line}: expected {what} alone on the line, got {' '.join(tokens)!r}")
    try:
        value = int(tokens[0])
    except ValueError:
        raise file_error(path, f"line {line}: expected {what}, got {tokens[0]!r}") from None
    if value < 0:
        raise file_error(path, f"line {line}: {what} must not be negative, got {value}")
    return value


def _sources(tokens: list[str], ref: int, path: Path, line: int) -> list[tuple[int, float]]:
    try:
        count = int(tokens[0])
    except ValueError:
        raise file_error(path, f"line {line}: expected the number of source views, got {tokens[0]!r}") from None
    if count < 0 or len(tokens) != 1 + 2 * count:
        raise file_error(
            path, f"line {line}: says {count} source views, which needs {1 + 2 * count} numbers, found {len(tokens)}"
        )
    sources: list[tuple[int, float]] = []
    seen: set[int] = set()
    for k in range(count):
        id_text, score_text = tokens[1 + 2 * k], tokens[2 + 2 * k]
        try:
            src, score = int(id_text), float(score_text)
        except ValueError:
            raise file_error(path, f"line {line}: bad source entry {id_text!r} {score_text!r}") from None
        if src < 0 or not math.isfinite(score):
            raise file_error(path, f"line {line}: bad source entry {id_text!r} {score_text!r}")
        if src == ref:
            raise file_error(path, f"line {line}: view {ref} lists itself as a source")
        if src in seen:
            raise file_error(path, f"line {line}: source view {src} is listed twice")
        seen.add(src)
        sources.append((src, score))
    return sources
