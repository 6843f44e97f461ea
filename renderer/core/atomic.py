"""Write outputs under a temporary name and rename them into place only when complete.

Every writer of the package (clips, PNG folders, sidecars, distortion folders, score files,
study results and ledgers) goes through ``atomic_path``, so one set of rules holds for all:

- The temporary is a hidden sibling named after its owner:
  ``.<name>.<host>.<pid>-<start time>.<random>.part<suffix>`` (``.old`` for a folder being
  replaced). While the owner lives it also holds an advisory lock on it.
- An exception, KeyboardInterrupt and SIGTERM included (renderer.core.signals), removes the
  temporary. A process killed outright (SIGKILL, a crash, power loss) cannot, so every
  ``atomic_path`` first sweeps its folder for temporaries of this naming whose owner is gone
  (``remove_stale``): same host, no live process with that pid and start time, no lock
  held. Temporaries written by other
  hosts sharing the folder are left alone, since this host cannot tell whether they are
  still being written.
- Missing folders on the way to an output are created, except directly under the
  filesystem root (``/results/x.csv`` with no ``/results`` is refused: a typo, or a volume
  that is not mounted). An output that exists with the wrong kind (a file where a folder
  is wanted or the reverse) is refused before any work, naming the path.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import secrets
import shutil
import socket
from collections.abc import Iterator
from pathlib import Path

from renderer.core.errors import RendererError

# A write that ran out of room: a full disk, a quota, the file-size limit (RLIMIT_FSIZE,
# where SIGXFSZ is ignored, as Python does).
FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
# Longest file name most filesystems take (NAME_MAX), in bytes.
_NAME_MAX = 255
_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>[0-9]+)"
                        r"(?:-(?P<start>[0-9]+))?\.(?P<token>[0-9a-f]{8})\.(?P<kind>part|old)"
                        r"(?P<suffix>\.[^./]+)?$")


def _host() -> str:
    """This machine's name as it appears in temporary names (letters, digits and '-')."""
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:63] or "localhost"


def _stat_fields(pid: int) -> list[str] | None:
    """/proc/<pid>/stat after the command name: state, ppid, ... (None without /proc)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()


def _start_time(pid: int) -> str | None:
    """When the process started (clock ticks since boot): with the pid, it names one
    process, where the pid alone is soon reused on a busy machine."""
    fields = _stat_fields(pid)
    return fields[19] if fields and len(fields) > 19 else None


def _owner() -> str:
    start = _start_time(os.getpid())
    return f"{os.getpid()}-{start}" if start else str(os.getpid())


def _temp_name(final: Path, kind: str, keep_suffix: bool) -> str:
    """``.<name>.<host>.<pid>-<start>.<token>.<kind><suffix>``, the name shortened to fit
    NAME_MAX."""
    name, suffix = (final.stem, final.suffix) if keep_suffix else (final.name, "")
    tail = f".{_host()}.{_owner()}.{secrets.token_hex(4)}.{kind}{suffix}"
    room = _NAME_MAX - 1 - len(tail.encode())
    # The length on disk: fsencode also counts bytes of a name that is not UTF-8.
    while len(os.fsencode(name)) > room:
        name = name[:-1]
    return f".{name}{tail}"


# --- output paths ----------------------------------------------------------------------------

def _nearest_existing(path: Path) -> Path:
    path = Path(os.path.abspath(path))
    while not path.exists() and path.parent != path:
        path = path.parent
    return path


def _path_problem(final: Path, folder: bool) -> str | None:
    """Why ``final`` cannot be written as a file (or a folder), or None."""
    final = Path(final)
    if final.exists():
        if folder and not final.is_dir():
            return "exists and is not a folder"
        if not folder and final.is_dir():
            return "is a folder; give a file name"
    parent = final.parent
    existing = _nearest_existing(parent)
    if not existing.is_dir():
        return f"cannot create folder {parent} ({existing} is a file)"
    missing = Path(os.path.abspath(parent))
    if missing != existing:
        while missing.parent != existing:
            missing = missing.parent
        if existing.parent == existing:
            return (f"folder {missing} does not exist (not creating a folder at the filesystem "
                    f"root)")
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"folder {existing} is not writable"
    return None


def check_output(path: Path | str, *, option: str | None = None, folder: bool = False) -> None:
    """Fail before any work when ``path`` cannot become an output file (or ``folder``).

    The message names ``option`` (a command-line flag) and the path. Nothing is created.
    """
    problem = _path_problem(Path(path), folder)
    if problem is not None:
        where = f"{option} {path}" if option else str(path)
        raise RendererError(f"{where}: {problem}")


def check_writable_dir(directory: Path) -> None:
    """Fail early, naming the folder, when outputs cannot be created in it."""
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise RendererError(f"{directory}: output folder is a file")
    problem = _path_problem(directory / "_", folder=False)
    if problem is not None:
        raise RendererError(f"{directory}: output folder: {problem}")


def _make_parent(final: Path, folder: bool) -> Path:
    problem = _path_problem(final, folder)
    if problem is not None:
        raise RendererError(f"{final}: {problem}")
    parent = final.parent if str(final.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RendererError(f"{final}: cannot create output folder ({exc.strerror})") from None
    return parent


# --- stale temporaries -----------------------------------------------------------------------

def _process_alive(pid: int, start: str | None) -> bool:
    """Whether the process that wrote ``pid`` (and ``start``) into a name still runs."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # someone else's process
    fields = _stat_fields(pid)
    if fields is None:
        return True  # no /proc: the pid is all there is to go by
    # A killed process stays a zombie until its (new) parent reaps it: it writes nothing.
    if fields[0] in ("Z", "X"):
        return False
    return start is None or len(fields) <= 19 or fields[19] == start


def _lock_held(path: Path) -> bool:
    """True when some process holds the advisory lock of a temporary (see _hold)."""
    try:
        fd = os.open(path, os.O_RDONLY if path.is_dir() else os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False  # no locks on this filesystem: the pid alone decides
    finally:
        os.close(fd)
    return False


def _owner_gone(match: re.Match[str], path: Path) -> bool:
    # The pid can be trusted only on this host; the lock guards against another pid
    # namespace (a container) that shares the host name and the folder.
    return (match["host"] == _host() and not _process_alive(int(match["pid"]), match["start"])
            and not _lock_held(path))


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def remove_stale(folder: Path | str, *, recursive: bool = False) -> list[Path]:
    """Remove temporaries of this module's naming in ``folder`` whose owner is gone.

    A ``.old`` folder whose final path is missing is the previous output of a replacement
    cut short between its two renames: it is put back. Returns the paths removed (or
    restored). Entries of other names, live owners or other hosts are never touched.
    """
    folder = Path(folder)
    cleaned: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return cleaned
    for entry in entries:
        match = _TEMP_NAME.match(entry.name)
        path = Path(entry.path)
        if match is None:
            if recursive and entry.is_dir(follow_symlinks=False):
                cleaned += remove_stale(path, recursive=True)
            continue
        if not _owner_gone(match, path):
            continue
        final = folder / match["name"]
        if match["kind"] == "old" and not final.exists() and not final.is_symlink():
            with contextlib.suppress(OSError):
                os.replace(path, final)
                cleaned.append(path)
                continue
        _remove(path)
        cleaned.append(path)
    return cleaned


# --- writing ---------------------------------------------------------------------------------

# This process's temporaries in flight, for an exit that cannot unwind (signals.py).
_OWN: set[Path] = set()


def remove_own_temporaries() -> None:
    """Remove every temporary this process is writing (a forced exit's last act)."""
    for path in list(_OWN):
        _remove(path)
        _OWN.discard(path)


def _create(parent: Path, final: Path, is_dir: bool) -> tuple[Path, int]:
    """A new temporary sibling and an open descriptor holding its lock."""
    umask = os.umask(0)
    os.umask(umask)
    for _ in range(100):
        tmp = parent / _temp_name(final, "part", keep_suffix=not is_dir)
        try:
            if is_dir:
                os.mkdir(tmp, 0o777 & ~umask)
                fd = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY)
            else:
                fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666 & ~umask)
        except FileExistsError:
            continue
        with contextlib.suppress(OSError):  # filesystems without locks: the pid suffices
            fcntl.flock(fd, fcntl.LOCK_SH if is_dir else fcntl.LOCK_EX)
        _OWN.add(tmp)
        return tmp, fd
    raise RendererError(f"{final}: cannot create a temporary name beside it")


@contextlib.contextmanager
def atomic_path(final: Path | str, *, is_dir: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``final``; on success rename it to ``final``.

    The temporary name keeps the final suffix (ffmpeg picks its muxer from it). On any
    exception, including KeyboardInterrupt, the temporary file or folder is removed and
    nothing appears at ``final``. An existing ``final`` is replaced only on success.
    Stale temporaries of killed writers in the same folder are removed first.
    """
    final = Path(final)
    parent = _make_parent(final, is_dir)
    remove_stale(parent)
    try:
        tmp, fd = _create(parent, final, is_dir)
    except OSError as exc:
        if exc.errno in FULL_ERRNOS:
            raise RendererError(f"{final}: {os.strerror(exc.errno)}") from None
        raise RendererError(f"{final}: cannot write output ({exc.strerror})") from None
    try:
        try:
            yield tmp
            if is_dir and final.is_dir():
                # Two renames: a process killed between them leaves the previous output
                # under the .old name, which remove_stale puts back.
                old = parent / _temp_name(final, "old", keep_suffix=False)
                os.replace(final, old)
                try:
                    os.replace(tmp, final)
                except BaseException:
                    os.replace(old, final)
                    raise
                _remove(old)
            else:
                os.replace(tmp, final)
        except BaseException:
            _remove(tmp)
            raise
    except OSError as exc:
        if exc.errno in (errno.EISDIR, errno.ENOTDIR, errno.ENOTEMPTY, errno.EEXIST):
            # The final path changed kind while the output was being written.
            raise RendererError(f"{final}: cannot replace it ({exc.strerror})") from None
        if exc.errno in FULL_ERRNOS:
            # Whatever wrote inside the block (ours, Pillow, matplotlib, shutil), the user
            # learns which output did not fit; the temporary is gone already.
            raise RendererError(f"{final}: {os.strerror(exc.errno)}") from None
        raise
    finally:
        _OWN.discard(tmp)
        os.close(fd)


def write_text_atomic(final: Path | str, text: str) -> None:
    with atomic_path(final) as tmp:
        tmp.write_text(text, encoding="utf-8")
