"""The one way files and folders are written: atomically, and only over what is ours.

A file is written to a temporary sibling, flushed to disk (``fsync``) and renamed over the
target, so a reader (or a power cut) never sees half a file. A folder (a run directory, a
trained policy) is filled in a temporary sibling ``.<name>.tmp-<pid>-<random>`` and renamed
into place at the end; a folder this tool wrote carries a marker file (``MARKER``), and only a
folder with the marker may be replaced (``--overwrite`` never deletes what is not ours).
A temporary folder left by a process killed outright is removed by the next writer of the
same target.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from ._version import __version__
from .errors import UserError

#: Marker file of a folder written by rarrl-des (JSON: what kind of folder, which version).
MARKER = ".rarrl-des.json"


# --- files ----------------------------------------------------------------------------------


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _temp_name(out: Path) -> Path:
    return out.with_name(f".{out.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def atomic_write_path(path: str | os.PathLike[str], write: Callable[[Path], Any]) -> Path:
    """``write(tmp)`` writes a file at the path it is given; it then replaces ``path``.

    For writers that take a path (``DataFrame.to_parquet``, ``savefig``, ``torch.save``).
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(out)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(out.parent)
    return out


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[Any]], Any], *,
                 binary: bool = False) -> Path:
    """``write(fh)`` writes into an open file (text: UTF-8, ``\\n`` line ends); it then
    replaces ``path``."""

    def to_path(tmp: Path) -> None:
        if binary:
            with open(tmp, "xb") as fh:
                write(fh)
        else:
            with open(tmp, "x", encoding="utf-8", newline="") as fh:
                write(fh)

    return atomic_write_path(path, to_path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda fh: fh.write(text))


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda fh: fh.write(data), binary=True)


# --- folders --------------------------------------------------------------------------------


def write_marker(folder: Path, kind: str, **fields: Any) -> None:
    """Mark ``folder`` as written by rarrl-des (``kind``: run, train, sweep, study, ...)."""
    record = {"kind": kind, "version": __version__, **fields}
    atomic_write_text(Path(folder) / MARKER, json.dumps(record, sort_keys=True) + "\n")


def read_marker(folder: Path) -> dict[str, Any] | None:
    """The marker of a folder rarrl-des wrote, or None (no marker, or not readable)."""
    try:
        record = json.loads((Path(folder) / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


#: What each kind of folder is called in a message.
KIND_NAMES = {"run": "run directory", "report": "report folder", "train": "training folder",
              "trainings": "folder of trainings", "sweep": "sweep folder",
              "trace": "trace folder", "calibration": "calibration folder",
              "reproduce": "reproduce folder"}


def kind_name(kind: str | None) -> str:
    """``run`` -> "run directory" (an unknown kind as "<kind> folder")."""
    return KIND_NAMES.get(str(kind), f"{kind} folder")


def check_replaceable(out: Path, overwrite: bool, what: str = "folder",
                      kind: str | None = None) -> None:
    """Refuse an existing ``out`` unless it is a folder that we wrote, of the same ``kind``
    (a run is replaced only by a run), and ``overwrite``. ``--overwrite`` is suggested only
    where it would be honoured. ``kind=None``: any folder of ours (kept for old callers)."""
    out = Path(out)
    if not out.exists() and not out.is_symlink():
        return
    if out.is_symlink() or not out.is_dir():
        raise UserError(f"{out}: exists and is not a folder written by rarrl-des; not replaced "
                        "(choose another --out)")
    marker = read_marker(out)
    if marker is None:
        raise UserError(f"{out}: already exists and was not written by rarrl-des (no {MARKER}); "
                        "--overwrite replaces only folders this tool wrote (choose another --out)")
    if kind is not None and marker.get("kind") != kind:
        raise UserError(f"{out}: is a {kind_name(marker.get('kind'))} of rarrl-des, not a "
                        f"{what}; not replaced, even with --overwrite (choose another --out)")
    if not overwrite:
        raise UserError(f"{out}: {what} already exists (pass --overwrite to replace it)")


def claim_folder(out: Path, kind: str, what: str = "folder") -> Path:
    """A folder a command writes into over time (``reproduce``): a new or empty one, or one
    it marked itself before; it is created and marked. Never a user's folder."""
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a folder (choose another --out)")
    marker = read_marker(out) if out.is_dir() else None
    if out.is_dir() and any(out.iterdir()) and (marker or {}).get("kind") != kind:
        found = f"is a {kind_name(marker.get('kind'))} of rarrl-des" if marker else \
            f"was not written by rarrl-des (no {MARKER})"
        raise UserError(f"{out}: exists and {found}; the {what} is written only into a new "
                        "folder or one it wrote (choose another --out)")
    check_writable(out, what)
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_marker(out, kind)
    except OSError as e:
        raise UserError(f"{out}: cannot write the {what} ({e.strerror or e})") from None
    return out


def check_replaceable_file(path: Path, overwrite: bool, what: str = "file",
                           ours: Callable[[Path], bool] | None = None) -> None:
    """A single output file: refuse a folder, an existing file that is not one this tool
    wrote (``ours`` says; a run's ``run.json`` is not a Chrome trace), and one that is unless
    ``overwrite`` (then suggested)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{path}: names a folder; give a file name for the {what}")
    if path.exists() or path.is_symlink():
        if path.is_symlink() or not path.is_file() or (ours is not None and not ours(path)):
            raise UserError(f"{path}: exists and is not a {what} written by rarrl-des; not "
                            "replaced, even with --overwrite (choose another path)")
        if not overwrite:
            raise UserError(f"{path}: already exists (pass --overwrite to replace the {what})")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def remove_stale_temporaries(out: Path) -> list[Path]:
    """Remove the ``.<name>.tmp-<pid>-*`` / ``.<name>.old-<pid>`` folders beside ``out`` whose
    process no longer runs (left by a writer killed outright); returns them."""
    out = Path(out).resolve()
    removed = []
    try:
        siblings = list(out.parent.glob(f".{out.name}.*"))
    except OSError:
        return removed
    for d in siblings:
        rest = d.name[len(out.name) + 2:]
        kind, _, tail = rest.partition("-")
        pid = tail.split("-", 1)[0]
        if kind in ("tmp", "old") and pid.isdigit() and d.is_dir() and not _pid_alive(int(pid)):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def _file_in_the_way(out: Path) -> Path | None:
    """The first ancestor of ``out`` that exists but is not a folder."""
    for a in reversed(out.parents):
        if a.exists() and not a.is_dir():
            return a
    return None


def check_writable(out: Path, what: str = "folder") -> None:
    """Fail now, not after the work, if a folder ``out`` could not be created."""
    out = Path(out).resolve()
    blocker = _file_in_the_way(out)
    if blocker is not None:
        raise UserError(f"{out}: cannot write the {what} ({blocker} is a file, not a folder)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = Path(tempfile.mkdtemp(prefix=f".{out.name}.probe-{os.getpid()}-", dir=out.parent))
        probe.rmdir()
    except OSError as e:
        raise UserError(f"{out}: cannot write the {what} ({out.parent}: {e.strerror or e})") from None


def stage_dir(out: Path, overwrite: bool, what: str = "folder",
              kind: str | None = None) -> Path:
    """Check that ``out`` may be written (or replaced: only a folder of ours of ``kind``);
    returns a fresh temporary sibling."""
    out = Path(out).resolve()
    check_replaceable(out, overwrite, what, kind)
    check_writable(out, what)
    try:
        remove_stale_temporaries(out)
        return Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
    except OSError as e:
        raise UserError(f"{out}: cannot write the {what} ({out.parent}: {e.strerror or e})") from None


def commit_dir(tmp: Path, out: Path, kind: str, overwrite: bool = False,
               **marker: Any) -> Path:
    """Mark the finished temporary folder and move it into place (replacing an old folder of
    ours if allowed). The temporary folder is removed if it cannot be committed."""
    out = Path(out).resolve()
    try:
        write_marker(tmp, kind, **marker)
        if out.exists() or out.is_symlink():
            old_marker = None if out.is_symlink() else read_marker(out)
            if not overwrite or old_marker is None or old_marker.get("kind") != kind:
                raise UserError(f"{out}: appeared while the {kind} was going on; not replaced"
                                + ("" if overwrite or old_marker is None
                                   or old_marker.get("kind") != kind
                                   else " (pass --overwrite to replace it)"))
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(out.parent)
    return out
