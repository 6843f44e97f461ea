"""The study's ledger: what each finished job wrote, so that a rerun can trust it or redo it.

One JSON file per job, ``OUTDIR/jobs/<job id>.json``, written (atomically) after every output
of the job is in place: its key, and for every output file its size, SHA-256 and
modification time. A rerun skips a job only when the key matches and its files still are
what was recorded: the size always; the SHA-256 for small files (cheap), for files whose
modification time changed, and for every file with ``verify``. Jobs downstream carry the
digest of these records in their own keys, so an output redone with different bytes redoes
everything made from it.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from renderer.core.hashing import file_sha256
from renderer.core.output import write_json

# Files up to this size are hashed on every check: sidecars, score files, distortion records,
# MTLs and small models cost microseconds; clips and big models only with --verify, or when
# their modification time says they were touched.
ALWAYS_HASHED_BYTES = 1 << 20


def _files_under(root: Path, outputs: list[str]) -> list[Path]:
    files = []
    for rel in outputs:
        path = root / rel
        if path.is_dir():
            files += sorted(p for p in path.rglob("*") if p.is_file())
        else:
            files.append(path)
    return files


def record_outputs(root: Path, outputs: list[str]) -> dict[str, dict[str, Any]]:
    """{path relative to ``root``: {"size", "sha256", "mtime_ns"}} of every file of
    ``outputs`` (paths relative to ``root``; a folder stands for every file in it)."""
    files = {}
    for path in _files_under(root, outputs):
        stat = path.stat()
        files[path.relative_to(root).as_posix()] = {
            "size": stat.st_size, "sha256": file_sha256(path), "mtime_ns": stat.st_mtime_ns}
    return files


def outputs_digest(files: dict[str, dict[str, Any]]) -> str:
    """One SHA-256 over the recorded files' names and contents (not their times)."""
    text = "".join(f"{name}\0{files[name]['sha256']}\n" for name in sorted(files))
    return hashlib.sha256(text.encode()).hexdigest()


def read_entry(path: Path) -> dict[str, Any] | None:
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return entry if isinstance(entry, dict) else None


def write_entry(path: Path, entry: dict[str, Any]) -> None:
    write_json(path, entry, indent=2)


def files_match(root: Path, entry: dict[str, Any], *, verify: bool = False,
                ) -> tuple[bool, bool]:
    """(whether the recorded files are still there as written, whether a recorded
    modification time is out of date although the content matched)."""
    files = entry.get("files")
    if not isinstance(files, dict) or not files:
        return False, False  # a ledger from before outputs were recorded: redo
    touched = False
    for name, recorded in files.items():
        path = root / name
        try:
            stat = os.stat(path)
            size, sha, mtime = recorded["size"], recorded["sha256"], recorded["mtime_ns"]
        except (OSError, KeyError, TypeError):
            return False, False
        if not path.is_file() or stat.st_size != size:
            return False, False
        if verify or size <= ALWAYS_HASHED_BYTES or stat.st_mtime_ns != mtime:
            try:
                if file_sha256(path) != sha:
                    return False, False
            except OSError:
                return False, False
            if stat.st_mtime_ns != mtime:
                recorded["mtime_ns"] = stat.st_mtime_ns
                touched = True
    return True, touched
