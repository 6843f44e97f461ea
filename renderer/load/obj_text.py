"""OBJ statements checked and made unambiguous before trimesh parses the geometry.

trimesh's OBJ parser is fast because it trusts its input: a comment after a statement breaks
that line's numbers; index 0 silently becomes vertex 1 (it shifts only positive indices);
an out-of-range ``vt`` or ``vn`` index silently drops the UVs or normals of the whole group;
and a group mixing face layouts (``f 1/1 2/1 3/1`` beside ``f 1 2 3 4 5 6``) is read with
the first line's layout, turning the hexagon into a textured triangle. So the text it is
given has passed through here first:

- Comments: ``#`` starts a comment anywhere on a line (Blender and most readers strip a
  trailing ``# ...``). Names keep a ``#`` only when the whole rest of their line is that
  name: an existing file for ``mtllib`` (resolved in obj.py), a defined material for
  ``usemtl`` (``mtl.resolve_material``).
- Face indices: 0, a positive index beyond the file's ``v``/``vt``/``vn`` count and a
  relative index reaching before the first element are errors naming the file and line.
  Indices may refer forward (trimesh reads every vertex before any face, as most readers do).
- Faces: a face line with fewer than three corners, and a corner cut short (``f 1/``,
  ``1/2/``: a file cut inside a face line) are errors naming the file and line (trimesh
  would drop the face silently).
- Face layouts: where one material's faces mix corners with and without ``vt`` (or ``vn``),
  the faces are regrouped by layout under their own synthetic material names, so each group
  trimesh reads is uniform and only the faces without UVs lose the texture.

The common case costs a few vectorised passes: every face line with one layout, positive
indices, all in range. Anything else (relative indices, mixed layouts, a bad index, line
continuations) takes one line-by-line pass, which is also what names the line at fault.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from renderer.core.errors import RendererError

DIRECTIVES = ("mtllib", "usemtl")
# Synthetic material names trimesh sees: m<index into the load's materials> (or "md" for
# faces before any usemtl), with ".<vt><vn>" flags when faces were regrouped by layout.
SYNTHETIC = re.compile(r"^m(\d+|d)(?:\.([01])([01]))?$")
_LEADING_SPACE = re.compile(r"^[ \t]+", re.M)
_KEYWORD_TAB = re.compile(r"^(v|vt|vn|vp|f|usemtl|mtllib|g|o|s)\t[ \t]*", re.M)
_ELEMENTS = {"v": 0, "vt": 1, "vn": 2}
_WHAT = ("vertex", "texture coordinate", "normal")


@dataclass
class Directive:
    start: int      # line start
    end: int        # line end (the newline, or the end of the text)
    kind: str       # "mtllib" or "usemtl"
    argument: str   # the rest of the line as written, comment included


@dataclass
class Scan:
    """Where the statements that need rewriting are: material directives and comments."""

    directives: list[Directive] = field(default_factory=list)
    comments: list[tuple[int, int]] = field(default_factory=list)  # spans to blank

    def arguments(self, kind: str) -> list[str]:
        return [d.argument for d in self.directives if d.kind == kind]


def scan(text: str) -> Scan:
    """Every ``mtllib``/``usemtl`` line and every comment.

    Found with str.find, which scans at memchr speed: a line-anchored regex over a 50 MB
    file costs more than the rest of the loader's own work.
    """
    out = Scan()
    for word in DIRECTIVES:
        i = text.find(word)
        while i >= 0:
            start = text.rfind("\n", 0, i) + 1
            end = _line_end(text, i)
            after = text[i + len(word): i + len(word) + 1]
            if not text[start:i].strip(" \t") and after in (" ", "\t"):
                out.directives.append(Directive(start, end, word,
                                                text[i + len(word): end].strip(" \t\r")))
            i = text.find(word, end)
    i = text.find("#")
    while i >= 0:
        start = text.rfind("\n", 0, i) + 1
        end = _line_end(text, i)
        head = text[start:i].split(None, 1)
        # A directive's whole line is rewritten; its argument decides what the '#' is.
        if not head or head[0] not in DIRECTIVES:
            out.comments.append((i if head else start, end))
        i = text.find("#", end)
    out.directives.sort(key=lambda d: d.start)
    return out


def _line_end(text: str, i: int) -> int:
    end = text.find("\n", i)
    return len(text) if end < 0 else end


def trimesh_text(text: str, found: Scan, usemtl_index: dict[str, int], path: Path
                 ) -> tuple[str, set[str]]:
    """The text trimesh parses, and the synthetic material names it uses.

    ``usemtl_index`` maps each usemtl argument (as written) to its material's index. Line
    numbers are kept (plus one line in front naming the synthetic material library), so
    errors found in the result name the line of the file.
    """
    edits = [(d.start, d.end, f"usemtl m{usemtl_index[d.argument]}" if d.kind == "usemtl"
              else "") for d in found.directives]
    edits += [(s, e, "") for s, e in found.comments]
    edits.sort()
    pieces = ["mtllib __materials__.mtl\n"]
    pos = 0
    for start, end, replacement in edits:
        pieces.append(text[pos:start])
        pieces.append(replacement)
        pos = end
    pieces.append(text[pos:])
    tm_text = "".join(pieces)
    if "\r" in tm_text:
        tm_text = tm_text.replace("\r\n", "\n")
    if "\t" in tm_text or "\n " in tm_text:
        # trimesh finds statements as "\nv ", "\nf ": indented or tab-separated ones would be
        # skipped, shifting every index after them.
        tm_text = _KEYWORD_TAB.sub(r"\1 ", _LEADING_SPACE.sub("", tm_text))
    names = {f"m{i}" for i in usemtl_index.values()}
    if "\\\n" in tm_text or not _faces_are_plain(tm_text):
        tm_text, names = line_by_line(tm_text, path)
    return tm_text, names


def element_counts(tm_text: str) -> tuple[int, int, int]:
    """Number of v, vt and vn statements, counted as trimesh finds them ("\nv " and so on;
    the text starts with the synthetic mtllib line, so no statement is missed)."""
    return tm_text.count("\nv "), tm_text.count("\nvt "), tm_text.count("\nvn ")


def _face_corners(tm_text: str) -> str:
    """The corners of every face line, separated by spaces (the "f " keywords dropped)."""
    first = tm_text.find("\nf ")
    if first < 0:
        return ""
    last = tm_text.rfind("\nf ")
    chunk = tm_text[first + 1: _line_end(tm_text, last + 1)]
    corners = chunk[2:].replace("\nf ", " ")
    if "\n" not in corners:
        return corners  # faces written in one run, as most exporters do: no per-line work
    return " ".join(line[2:] for line in chunk.split("\n") if line.startswith("f "))


def _short_face(tm_text: str) -> bool:
    """Whether some face line has fewer than three corners: a few vectorised passes over
    the face lines (a regular expression over them costs seconds at 500k faces)."""
    first = tm_text.find("\nf")
    if first < 0:
        return False
    # From the first face line to the end: a file cut short ends in its last one.
    text = np.frombuffer(tm_text[first:].encode("utf-8", "replace") + b"\n", np.uint8)
    # Words (the keyword and each corner) begin where a printable byte follows a blank,
    # tab, carriage return or line end: every byte up to the space is <= 32.
    words = np.flatnonzero((text[:-1] <= 32) & (text[1:] > 32)) + 1
    newlines = np.flatnonzero(text == 10)
    starts, ends = newlines[:-1] + 1, newlines[1:]
    after = np.minimum(starts + 1, len(text) - 1)
    face = (text[starts] == 102) & (text[after] <= 32)  # "f", then a blank or the line end
    count = np.searchsorted(words, ends[face]) - np.searchsorted(words, starts[face])
    return bool(np.any(count < 4))  # the keyword and three corners


def _faces_are_plain(tm_text: str) -> bool:
    """True when every face corner has one layout and every index is a positive one in
    range, and every face has three corners or more: then trimesh reads the faces as
    written. False means "look line by line"."""
    if _short_face(tm_text):
        return False
    body = _face_corners(tm_text)
    if not body:
        return True
    if "-" in body:
        return False  # relative indices: counted from the line, only line by line
    if "  " in body or "\t" in body or body.startswith(" ") or body.endswith(" "):
        body = " ".join(body.split())
    raw = np.frombuffer(body.encode("utf-8", "replace"), np.uint8)
    spaces = np.flatnonzero(raw == 32)
    slashes = np.flatnonzero(raw == 47)
    tokens = len(spaces) + 1
    per_corner, rest = divmod(len(slashes), tokens)
    if rest or per_corner > 2:
        return False
    if per_corner:
        # Every corner has the same number of slashes iff the k-th run of per_corner
        # slashes lies between the k-th pair of spaces.
        runs = slashes.reshape(tokens, per_corner)
        if not ((runs[:, 0] > np.r_[-1, spaces]).all()
                and (runs[:, -1] < np.r_[spaces, len(raw)]).all()):
            return False
    adjacent = np.count_nonzero(np.diff(slashes) == 1)  # "//": a corner without vt
    no_texture = adjacent > 0
    if no_texture and (per_corner != 2 or adjacent != tokens):
        return False
    slots = (("v",), ("v", "vt"), ("v", "vn") if no_texture else ("v", "vt", "vn"))[per_corner]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a partial read is detected by its length below
        values = np.fromstring(body.replace("//", " ").replace("/", " "), dtype=np.int64,
                               sep=" ")
    if len(values) != tokens * len(slots):
        return False
    totals = element_counts(tm_text)
    for j, kind in enumerate(slots):
        column = values[j::len(slots)]
        if column.min() < 1 or column.max() > totals[_ELEMENTS[kind]]:
            return False
    return True


def _logical_lines(tm_text: str) -> list[tuple[int, str]]:
    """(line number in the file, statement) with backslash continuations joined; line 0 is
    the synthetic mtllib line in front."""
    out: list[tuple[int, str]] = []
    pending: list[str] = []
    first = 0
    for number, line in enumerate(tm_text.split("\n")):
        if not pending:
            first = number
        if line.endswith("\\"):
            pending.append(line[:-1])
            continue
        pending.append(line)
        out.append((first, " ".join(pending)))
        pending = []
    if pending:
        out.append((first, " ".join(pending)))
    return out


def line_by_line(tm_text: str, path: Path) -> tuple[str, set[str]]:
    """Check every statement, naming the line of the first that cannot be drawn, and return
    the text with absolute face indices and faces grouped by corner layout per material."""
    statements = _logical_lines(tm_text)
    totals = [0, 0, 0]
    for _, line in statements:
        key = line.split(" ", 1)[0]
        if key in _ELEMENTS:
            totals[_ELEMENTS[key]] += 1
    seen = [0, 0, 0]
    out: list[str] = []
    names: set[str] = set()
    material = "md"
    group: str | None = None
    for number, line in statements:
        key, _, rest = line.partition(" ")
        if key in _ELEMENTS:
            element = _ELEMENTS[key]
            _check_numbers(rest, key, path, number)
            seen[element] += 1
            out.append(line)
        elif key == "usemtl":
            material = rest.strip()
        elif key == "f":
            corners = rest.split()
            if len(corners) < 3:
                raise RendererError(f"{path}:{number}: face '{line.strip()}' has "
                                    f"{len(corners)} corner{'s' * (len(corners) != 1)}; a "
                                    f"face needs at least 3 (a file cut short?)")
            refs = [_corner(c, seen, totals, path, number) for c in corners]
            has_uv = all(r[1] is not None for r in refs)
            has_normal = all(r[2] is not None for r in refs)
            name = f"{material}.{int(has_uv)}{int(has_normal)}"
            if name != group:
                out.append(f"usemtl {name}")
                names.add(name)
                group = name
            out.append("f " + " ".join(
                f"{v}/{t if has_uv else ''}/{n}" if has_normal else
                (f"{v}/{t}" if has_uv else str(v)) for v, t, n in refs))
        else:
            out.append(line)
    return "\n".join(out), names


def _check_numbers(rest: str, key: str, path: Path, number: int) -> None:
    values = rest.split()
    need = 1 if key == "vt" else 3
    try:
        [float(v) for v in values]
    except ValueError:
        raise RendererError(f"{path}:{number}: '{key} {rest.strip()}': expected numbers"
                            ) from None
    if len(values) < need:
        raise RendererError(f"{path}:{number}: '{key} {rest.strip()}' has {len(values)} "
                            f"number{'s' * (len(values) != 1)}, expected at least {need}")


def _corner(text: str, seen: list[int], totals: list[int], path: Path, number: int
            ) -> tuple[int, int | None, int | None]:
    parts = text.split("/")
    # Only vt may be left out, and only before a vn (v//vn): "1/" and "1/2/" are cut short.
    if len(parts) > 3 or not parts[0] or (len(parts) > 1 and not parts[-1]):
        raise RendererError(f"{path}:{number}: face corner {text!r} is not v, v/vt, v//vn "
                            "or v/vt/vn")
    out: list[int | None] = []
    for element, part in enumerate(parts):
        if not part:
            out.append(None)
            continue
        try:
            index = int(part)
        except ValueError:
            raise RendererError(f"{path}:{number}: face corner {text!r}: {part!r} is not an "
                                "index") from None
        out.append(_absolute(index, element, seen, totals, path, number))
    while len(out) < 3:
        out.append(None)
    return out[0], out[1], out[2]  # type: ignore[return-value]


def _absolute(index: int, element: int, seen: list[int], totals: list[int], path: Path,
              number: int) -> int:
    what = _WHAT[element]
    if index == 0:
        raise RendererError(f"{path}:{number}: face refers to {what} 0; OBJ indices start "
                            "at 1")
    if index < 0:
        # Relative: -1 is the last element read so far (OBJ spec).
        absolute = seen[element] + 1 + index
        if absolute < 1:
            raise RendererError(f"{path}:{number}: face refers to {what} {index}, before the "
                                f"first ({seen[element]} read so far)")
        return absolute
    if index > totals[element]:
        raise RendererError(f"{path}:{number}: face refers to {what} {index} but the file has "
                            f"{totals[element]}")
    return index
