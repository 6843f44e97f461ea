"""The commands' outputs: checked before any work, written one way.

Every console script declares its output options as ``Output`` records and checks them all
at once, with the files it will read, before it starts (``Outputs``); then it hands its
results to the same writers. The rules, the same for every command:

- **Checked first.** An output that cannot be written (a file where a folder is wanted, a
  folder that cannot be created, see ``core.atomic.check_output``) fails before any work,
  with a one-line message naming the option and the path (exit 1).
- **Never an input.** An output that is one of the inputs (the same path, or the same file
  by another name: a hard or symbolic link), an output whose companion file (a clip's
  sidecar) is an input, and a folder replaced as a whole that holds an input, are refused
  before any work, naming the option and the input (a usage error, exit 2). So are two
  options naming the same file.
- **``-`` is standard output** for the options that take it (``--json -``, ``--csv -``),
  and it replaces the table that would be printed there; at most one option takes it.
- **Atomic.** Files are written under a temporary name and renamed into place when complete
  (``core.atomic``), so a failed write leaves nothing at the final path. An existing
  character device, FIFO or socket (``/dev/stdout``, a named pipe) is written to directly:
  renaming over it would replace the device, not write to it.
- **Failures name the file.** A full disk or a file-size limit while writing is
  ``<path>: No space left on device`` or ``<path>: File too large`` (exit 1); standard
  output is named ``standard output``.
- **Any file name can be written.** Names come from the command line and the file system,
  where a name is bytes; Python carries bytes that are not UTF-8 as lone surrogates. In
  JSON, CSV and tables every such byte is written as ``\\xNN`` (a backslash, ``x`` and two
  lowercase hex digits), so that every output stays valid UTF-8: a file ``d\\xff.mp4``
  (byte 0xFF) appears as the eight characters ``d\\xff.mp4``. Names that are valid UTF-8
  are written unchanged.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import stat
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from renderer.core.atomic import atomic_path, check_output
from renderer.core.errors import RendererError, UsageError

STDOUT = "-"
STDOUT_NAME = "standard output"


# --- text -------------------------------------------------------------------------------------

def safe_text(text: str) -> str:
    """``text`` with every byte of a file name that is not UTF-8 written as ``\\xNN``.

    Python decodes such bytes to lone surrogates (os.fsdecode, the command line); encoding
    back with surrogateescape recovers the bytes, and backslashreplace spells out those
    that do not decode. Lone surrogates of any other origin become ``\\udNNN``.
    """
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        pass
    try:
        raw = text.encode("utf-8", "surrogateescape")
    except UnicodeEncodeError:
        return text.encode("utf-8", "backslashreplace").decode("utf-8")
    return raw.decode("utf-8", "backslashreplace")


def safe(document: Any) -> Any:
    """A copy of a JSON-like document with every string (keys too) made ``safe_text``."""
    if isinstance(document, str):
        return safe_text(document)
    if isinstance(document, Path):
        return safe_text(str(document))
    if isinstance(document, dict):
        return {safe(k) if isinstance(k, str) else k: safe(v) for k, v in document.items()}
    if isinstance(document, list | tuple):
        return [safe(v) for v in document]
    return document


def json_text(document: Any, indent: int | None = 1) -> str:
    """The one JSON spelling of every output: ``safe`` strings, a final newline."""
    return json.dumps(safe(document), indent=indent) + "\n"


def csv_text(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """CSV with ``\\n`` line ends, every cell ``safe``; None is an empty cell."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([safe_text(str(h)) for h in header])
    for row in rows:
        writer.writerow(["" if v is None else safe_text(str(v)) for v in row])
    return buffer.getvalue()


def table_text(rows: Sequence[Sequence[str]], title: Sequence[str] = ()) -> str:
    """An aligned plain-text table: the first column left-aligned, the others right-aligned,
    two spaces apart, after the ``title`` lines."""
    rows = [[safe_text(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))] if rows else []
    lines = [safe_text(t) for t in title]
    for r in rows:
        lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                               for i, (c, w) in enumerate(zip(r, widths, strict=True))))
    return "\n".join(lines)


# --- writing ----------------------------------------------------------------------------------

def write_stdout(text: str) -> None:
    """Write to standard output; a failure (a closed pipe, a full disk behind a redirect)
    is a RendererError naming it."""
    try:
        sys.stdout.write(text)
        sys.stdout.flush()
    except OSError as exc:
        # Nothing more can reach this stdout; point it at /dev/null so that the flush at
        # exit does not fail a second time with a traceback.
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        raise RendererError(f"{STDOUT_NAME}: {exc.strerror or exc}") from None


def _is_stream(path: Path) -> bool:
    """An existing character device, FIFO or socket (after symbolic links)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically ('-': standard output)."""
    if str(path) == STDOUT:
        write_stdout(data.decode("utf-8"))
        return
    path = Path(path)
    if _is_stream(path):
        try:
            with open(path, "wb") as handle:
                handle.write(data)
        except OSError as exc:
            raise RendererError(f"{path}: {exc.strerror or exc}") from None
        return
    # core.atomic turns a full disk or a size limit inside the block into "<path>: ...".
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        handle.write(data)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, document: Any, indent: int | None = 1) -> None:
    write_text(path, json_text(document, indent))


def write_csv(path: str | Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    write_text(path, csv_text(header, rows))


# --- checking ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Output:
    """One output option of a command.

    ``path``: as the user gave it (None: not given); ``folder``: the output is a folder;
    ``replaces``: the folder is replaced as a whole, so no input may lie inside it;
    ``stdout``: ``-`` means standard output; ``files`` and ``folders``: what the output
    writes when it is not ``path`` itself (a clip and its sidecar under ``-o DIR/``, or the
    default names when ``-o`` is not given), each replaced as a whole.
    """

    option: str
    path: str | Path | None
    folder: bool = False
    replaces: bool = False
    stdout: bool = False
    files: tuple[Path, ...] = ()
    folders: tuple[Path, ...] = ()

    @property
    def targets(self) -> tuple[Path, ...]:
        return self.files + self.folders

    @property
    def given(self) -> bool:
        return self.path is not None and str(self.path) != ""

    @property
    def to_stdout(self) -> bool:
        return self.given and self.stdout and str(self.path) == STDOUT

    @property
    def named(self) -> str:
        return f"{self.option} {self.path}" if self.given else f"the output (no {self.option})"


@dataclass(frozen=True)
class _Place:
    """Every spelling of a path that names it: as given, absolute, resolved, its inode."""

    text: str
    spellings: frozenset[str]
    inode: tuple[int, int] | None

    @classmethod
    def of(cls, path: str | Path) -> _Place:
        text = os.fspath(path)
        # realpath, unlike Path.resolve, never raises (a symbolic-link loop included).
        spellings = frozenset({os.path.abspath(text), os.path.realpath(text)})
        try:
            st = os.stat(text)
            inode: tuple[int, int] | None = (st.st_dev, st.st_ino)
        except (OSError, ValueError):
            inode = None
        return cls(text, spellings, inode)

    def same(self, other: _Place) -> bool:
        return bool(self.spellings & other.spellings) or (
            self.inode is not None and self.inode == other.inode)

    def holds(self, other: _Place) -> bool:
        """Whether ``other`` is this path or lies inside it (a folder)."""
        return self.same(other) or any(o.startswith(s.rstrip(os.sep) + os.sep)
                                       for s in self.spellings for o in other.spellings)


def _clash(target: _Place, places: Sequence[_Place], whole: bool) -> _Place | None:
    for place in places:
        if (target.holds(place) if whole else target.same(place)):
            return place
    return None


def refuse_inputs(named: str, targets: Iterable[str | Path],
                  inputs: Iterable[str | Path]) -> None:
    """UsageError when one of ``targets`` (files or folders an output replaces as a whole)
    is one of the ``inputs`` or holds one. ``named`` says whose outputs these are."""
    places = [_Place.of(p) for p in inputs]
    for path in targets:
        clash = _clash(_Place.of(path), places, whole=True)
        if clash is not None:
            raise UsageError(f"{named}: would overwrite the input {clash.text} (writing "
                             f"{path})")


def check_outputs(outputs: Sequence[Output], inputs: Iterable[str | Path] = ()) -> None:
    """Refuse, before any work, outputs that cannot be written or would overwrite an input
    (module docstring). RendererError (exit 1) for a path that cannot be written,
    UsageError (exit 2) for outputs that contradict the inputs or each other."""
    given = [o for o in outputs if o.given or o.targets]
    to_stdout = [o for o in given if o.to_stdout]
    if len(to_stdout) > 1:
        raise UsageError(f"{to_stdout[0].option} - and {to_stdout[1].option} -: only one "
                         f"output can go to standard output")
    for out in given:
        if out.given and str(out.path) == STDOUT and not out.stdout:
            raise UsageError(f"{out.option} -: this output cannot go to standard output; "
                             f"give a path (./- for a file named '-')")
    files = [o for o in given if not o.to_stdout]
    for out in files:
        if out.given:
            check_output(out.path, option=out.option, folder=out.folder)  # type: ignore[arg-type]
        for target in out.files:
            check_output(target, option=out.option)
        for target in out.folders:
            check_output(target, option=out.option, folder=True)
    places = [_Place.of(p) for p in inputs]
    seen: list[tuple[_Place, Output]] = []
    for out in files:
        # A folder written into (not replaced) may be an input folder: only the files it
        # receives (its targets) matter.
        if out.given and (out.replaces or not out.folder):
            target = _Place.of(out.path)  # type: ignore[arg-type]
            clash = _clash(target, places, whole=out.folder and out.replaces)
            if clash is not None and target.same(clash):
                how = "is the input" if target.spellings & clash.spellings else \
                    "is the same file as the input"
                raise UsageError(f"{out.named}: {how} {clash.text}")
            if clash is not None:
                raise UsageError(f"{out.named}: holds the input {clash.text}, and the "
                                 f"folder is replaced as a whole")
        refuse_inputs(out.named, out.targets, inputs)
        for path in (out.targets or (out.path,)):
            target = _Place.of(path)  # type: ignore[arg-type]
            for earlier, other in seen:
                if earlier.same(target):
                    # Within one output: a clip named like its own sidecar (-o x.json).
                    raise UsageError(f"{out.named}: is also {other.named}" if other is not out
                                     else f"{out.named}: would write two files as {path}")
            seen.append((target, out))


class Outputs:
    """A command's output options, checked on creation (``check_outputs``), then written
    through the writers above by option."""

    def __init__(self, outputs: Iterable[Output], inputs: Iterable[str | Path] = ()) -> None:
        self._outputs = list(outputs)
        check_outputs(self._outputs, inputs)

    def _path(self, option: str) -> str | Path | None:
        for out in self._outputs:
            if out.option == option and out.given:
                return out.path
        return None

    @property
    def stdout_taken(self) -> bool:
        """Whether an option writes to standard output (then no table is printed)."""
        return any(o.to_stdout for o in self._outputs)

    def json(self, option: str, document: Any, indent: int | None = 1) -> None:
        path = self._path(option)
        if path is not None:
            write_json(path, document, indent)

    def csv(self, option: str, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
        path = self._path(option)
        if path is not None:
            write_csv(path, header, rows)

    def table(self, text: str) -> None:
        """Print ``text`` (a table, a summary) unless an output took standard output."""
        if not self.stdout_taken:
            write_stdout(text + "\n")
