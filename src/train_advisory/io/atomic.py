"""Atomic output files: whoever reads an output (or the next run, after a crash, a full disk or a
file-size limit half-way through a write) finds the previous file or the new one, never a part.

    write_text(out / "plan.json", text)          # or write_bytes
    with atomic_open(path, "w") as fh:           # a file object, for writers that stream
        json.dump(doc, fh)
    with atomic_path(out / "fig7.png") as tmp:   # a path, for writers that want one (savefig)
        fig.savefig(tmp)
    with atomic_files(out) as stage:             # several files written into a folder by name
        write_figures(report, stage)             # each lands in ``out`` under its own name

The new content goes to a temporary file in the target's folder (``.<stem>.<random>.tmp<suffix>``:
hidden, same file system, the suffix kept so that savefig picks the format), is flushed and
fsynced, gets the permissions a plain ``open`` would give it, and is renamed over the target with
``os.replace``; then the folder is fsynced. On any error the temporary file is removed, the target
left as it was, and the error raised: an ``OSError`` of the writing (full disk, file-size limit,
permission, I/O error) as an :class:`~train_advisory.errors.OutputError` naming the target.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from train_advisory.errors import OutputError


def _umask() -> int:
    try:   # Linux: read it, rather than set and restore it (which races with other threads)
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def temp_name(target: str | Path) -> Path:
    """A fresh temporary name beside ``target`` (not created)."""
    target = Path(target)
    return target.with_name(f".{target.stem}.{secrets.token_hex(4)}.tmp{target.suffix}")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:   # some file systems cannot sync a folder; the rename is still atomic
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


def _commit(tmp: Path, target: Path) -> None:
    """The written ``tmp`` (flushed) over ``target``: fsync, mode, rename, fsync of the folder."""
    _fsync_file(tmp)
    os.chmod(tmp, _FILE_MODE)
    os.replace(tmp, target)
    _fsync_dir(target.parent)


@contextlib.contextmanager
def _writing(target: Path | Callable[[OSError], Path]) -> Iterator[None]:
    """An ``OSError`` of the writing inside the block, raised as an :class:`OutputError` naming
    ``target`` (or the path ``target(error)`` gives)."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(target(exc) if callable(target) else target, exc) from exc


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO]:
    """A new file object whose content replaces ``path`` when the block ends without an error
    (``mode``: ``"w"`` or ``"wb"``)."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files: mode 'w' or 'wb', not {mode!r}")
    target = Path(path)
    tmp = temp_name(target)
    with _writing(target):
        fh = open(tmp, "xb" if mode == "wb" else "x", encoding=None if mode == "wb" else encoding)
    try:
        with _writing(target):
            with fh:
                yield fh
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, _FILE_MODE)
            os.replace(tmp, target)
    except BaseException:
        _remove(tmp)
        raise
    _fsync_dir(target.parent)


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def write_text(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    with atomic_open(path, "w", encoding=encoding) as fh:
        fh.write(text)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path for a writer that wants a path; what it wrote there replaces ``path``
    when the block ends without an error. A writer that wrote nothing leaves ``path`` as it was."""
    target = Path(path)
    tmp = temp_name(target)
    try:
        with _writing(target):
            yield tmp
            if tmp.exists():
                _commit(tmp, target)
    except BaseException:
        _remove(tmp)
        raise


def _failed_name(stage: Path, exc: OSError) -> str:
    """The staged file a write error was about: the error's own file name, else (a failed write()
    names none) the staged file written last."""
    if isinstance(exc.filename, (str, os.PathLike)) and Path(exc.filename).parent == stage:
        return Path(exc.filename).name
    files = [p for p in stage.iterdir() if p.is_file()]
    return max(files, key=lambda p: p.stat().st_mtime_ns).name if files else ""


@contextlib.contextmanager
def atomic_files(folder: str | Path) -> Iterator[Path]:
    """A hidden staging folder inside ``folder``: when the block ends without an error, every file
    written into it replaces the file of the same name in ``folder`` (each one atomically); on an
    error none does. The staging folder is removed either way."""
    out = Path(folder)
    with _writing(out):
        stage = Path(tempfile.mkdtemp(prefix=".staging-", dir=out))
    try:   # the file meant by an error: the staged one's name in ``out``
        with _writing(lambda exc: (out / _failed_name(stage, exc)) if stage.is_dir() else out):
            yield stage
            for item in sorted(stage.iterdir()):
                if item.is_file():
                    _fsync_file(item)
                    os.chmod(item, _FILE_MODE)
            for item in sorted(stage.iterdir()):
                if item.is_file():
                    os.replace(item, out / item.name)
            _fsync_dir(out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
