"""Where a job writes: its output folder, created before the work starts and removed again if the
job fails before writing into it, and files replaced atomically (never half-written)."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import threading
from collections.abc import Iterator
from pathlib import Path


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``path`` through a temporary file and ``os.replace``: readers see the old file or the new."""
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(data, bytes):
        tmp.write_bytes(data)
    else:
        tmp.write_text(data)
    os.replace(tmp, path)


@contextlib.contextmanager
def ctrl_c_held() -> Iterator[None]:
    """Ctrl-C (SIGINT) waits while the body writes, then interrupts: a KeyboardInterrupt raised in the middle
    of a write (torch's zip writer, cut so, fails with a RuntimeError instead) would end a run with a crash
    where it should end with its model saved. Outside the main thread (no signal handlers there), nothing is
    held."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def png_bytes(fig, **savefig) -> bytes:
    """A matplotlib figure as PNG bytes (``savefig``'s keywords, e.g. ``dpi``); the figure is closed."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig)
    plt.close(fig)
    return buf.getvalue()


def save_png(fig, path: Path, **savefig) -> None:
    """Write ``fig`` to ``path`` as PNG, atomically (:func:`png_bytes`, :func:`write_atomic`)."""
    write_atomic(path, png_bytes(fig, **savefig))


def _why_not(path: Path, exc: OSError) -> str:
    if isinstance(exc, (NotADirectoryError, FileExistsError)):
        blocker = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), None)
        if blocker is not None:
            return f"{blocker} is a file, not a folder"
    return exc.strerror or str(exc)


@contextlib.contextmanager
def output_folder(path: str | os.PathLike, flag: str = "--out") -> Iterator[Path]:
    """Create the folder ``path`` (with parents) and yield it; if the body raises, remove the folders
    this call created that are still empty, so a failed job leaves nothing behind. A folder that
    cannot be created or written raises ValueError naming ``flag``, before any work is done.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp, output_folder(Path(tmp) / "a" / "b") as out:
    ...     out.is_dir()
    True
    """
    path = Path(path)
    created = [p for p in (path, *path.parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".robosync-write-test-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError as exc:
        _remove_empty(created)
        raise ValueError(f"{flag} {path}: cannot create or write this folder ({_why_not(path, exc)}); "
                         "expected a folder path you can write to") from None  # fmt: skip
    try:
        yield path
    except BaseException:
        _remove_empty(created)
        raise


def _remove_empty(folders: list[Path]) -> None:
    for p in folders:  # deepest first
        with contextlib.suppress(OSError):
            p.rmdir()  # only succeeds on an empty folder


def check_run_folder(path: str | os.PathLike, overwrite: bool, marker: str = "args.json", flag: str = "--out") -> bool:
    """Whether the run folder ``path`` must be emptied before a new run writes into it: False for a new
    or empty folder, True for a finished run's (it holds ``marker``) when ``overwrite``. ValueError,
    before any work, for a file, for a run's folder without ``overwrite`` and for any other
    non-empty folder (its files are not a run's: robosync never deletes them)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path} is a file; expected a run folder (a new or an empty one)")
    if not path.is_dir() or not any(path.iterdir()):
        return False
    if not (path / marker).is_file():
        raise ValueError(f"{flag} {path} is a folder that holds other files, not a run (no {marker}); "
                         f"choose a new {flag}")  # fmt: skip
    if not overwrite:
        raise ValueError(f"{flag} {path} holds a run already; give --overwrite to replace it, or choose a new {flag}")
    return True


def empty_run_folder(path: str | os.PathLike) -> None:
    """Remove the run folder ``path`` that :func:`check_run_folder` allowed to replace."""
    shutil.rmtree(path)
