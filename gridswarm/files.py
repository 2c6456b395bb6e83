"""Files the commands read and write: only regular files in, of a bounded size; every output
written whole or not at all.

A command's input (a scenario, a study, a graph, a recording) may be any path a user types,
``/dev/zero`` included: :func:`read_input` reads only regular files, and none larger than a limit,
so a wrong path costs one line, not the machine's memory. Every file a command writes goes to
``<name>.part`` beside it and is renamed into place once complete (:func:`write_atomic`), so a
full or read-only disk leaves nothing that reads as complete; :func:`os_error_line` names the
path and the cause of such a failure in one line.
"""

from __future__ import annotations

import errno
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import BinaryIO

__all__ = ["INPUT_LIMIT", "atomic_file", "check_regular", "disk_trouble", "distinct_output",
           "named", "os_error_line", "read_input", "write_atomic", "write_failure"]

INPUT_LIMIT = 16 * 1024 * 1024
"""Largest text input read (bytes): scenario, study and graph files are a few kB."""


def check_regular(path: str | Path, what: str = "file") -> Path:
    """``path`` if it names a regular file; else :class:`FileNotFoundError` or :class:`ValueError`
    naming it (a device, a fifo or a folder is never read).

    >>> check_regular("/dev/null")
    Traceback (most recent call last):
    ...
    ValueError: /dev/null: not a regular file
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(errno.ENOENT, "no such file", str(p))
    if not p.is_file():
        raise ValueError(f"{p}: is a folder, not a {what}" if p.is_dir()
                         else f"{p}: not a regular file")
    return p


def read_input(path: str | Path, *, limit: int = INPUT_LIMIT, what: str = "file") -> bytes:
    """The bytes of the regular file ``path``, refused with :class:`ValueError` past ``limit``.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = Path(d) / "a.toml"
    ...     _ = p.write_text("x = 1")
    ...     read_input(p), read_input(p, limit=2)
    Traceback (most recent call last):
    ...
    ValueError: ... is 5 bytes, more than the 2 a file may have here
    """
    p = check_regular(path, what)
    with p.open("rb") as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        size = p.stat().st_size
        raise ValueError(f"{p}: {what} is {size} bytes, more than the {limit} a file may have here")
    return data


@contextmanager
def atomic_file(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file open for writing at ``<path>.part``, renamed to ``path`` when the block ends
    without an error (flushed and synced first); on any error the part file is removed, and an
    operating-system error that names no file (a ``write`` on a full disk) is raised naming
    ``path``."""
    dst = Path(path)
    tmp = dst.with_name(dst.name + ".part")
    try:
        with tmp.open("wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dst)
    except OSError as exc:
        with suppress(OSError):
            tmp.unlink(missing_ok=True)
        if exc.filename is None:  # a write or a flush: name the file it was for
            raise named(exc, dst) from exc
        raise
    except BaseException:
        with suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise


def named(exc: OSError, path: str | Path) -> OSError:
    """``exc`` with ``path`` as its file name (the same errno and cause): an error of a write
    or a flush names no file, and one line must.

    >>> os_error_line(named(OSError(errno.ENOSPC, "No space left on device"), "a/b.csv"))
    'a/b.csv: no space left on device (ENOSPC)'
    """
    if exc.filename is not None or exc.errno is None:
        return exc
    return type(exc)(exc.errno, exc.strerror or str(exc), str(path))


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` whole or not at all.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     write_atomic(Path(d) / "r.json", "{}")
    ...     sorted(p.name for p in Path(d).iterdir())
    ['r.json']
    """
    with atomic_file(path) as fh:
        fh.write(data.encode() if isinstance(data, str) else data)


def os_error_line(exc: OSError) -> str:
    """One line naming the path and the cause of an operating-system error.

    >>> os_error_line(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "/mnt/x/report.json"))
    '/mnt/x/report.json: no space left on device (ENOSPC)'
    """
    name = errno.errorcode.get(exc.errno or 0)
    cause = (exc.strerror or str(exc)).rstrip(".").lower()
    where = f"{exc.filename}: " if exc.filename else ""
    return f"{where}{cause}" + (f" ({name})" if name else "")


def distinct_output(out: str | os.PathLike[str], *inputs: str | os.PathLike[str]) -> Path:
    """``out`` as a :class:`~pathlib.Path` if it is none of ``inputs`` (by resolved path, or the
    same file under another name); else :class:`gridswarm.exceptions.UsageError`, before anything
    is written (an output over its own input destroys it).

    >>> distinct_output("a/../run.mcap", "run.mcap")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    gridswarm.exceptions.UsageError: a/../run.mcap: is the input run.mcap; write the output to an...
    """
    from gridswarm.exceptions import UsageError

    dst = Path(out)
    for src in map(Path, inputs):
        same = dst.resolve() == src.resolve()
        if not same and dst.exists() and src.exists():
            same = os.path.samefile(dst, src)
        if same:
            raise UsageError(f"{dst}: is the input {src}; write the output to another file")
    return dst


def disk_trouble(path: str | Path) -> OSError | None:
    """The error a write of ``path`` would meet now from its file system: ``EROFS`` when it is
    mounted read-only, ``ENOSPC`` when under 1 MiB (or 2% of a small one) is left; None when
    neither (or unknown).
    """
    try:
        st = os.statvfs(Path(path).parent)
    except OSError:
        return None
    if st.f_flag & os.ST_RDONLY:
        code = errno.EROFS
    elif st.f_bavail * st.f_frsize < min(1024 * 1024, st.f_blocks * st.f_frsize // 50):
        code = errno.ENOSPC
    else:
        return None
    return OSError(code, os.strerror(code), str(path))


def write_failure(path: str | Path, detail: str = "") -> OSError:
    """The :class:`OSError` of a write to ``path`` that failed without an error number (a
    library's writer thread that stopped): the number in ``detail`` if it gives one ("os error
    28"), else :func:`disk_trouble`'s, else ``EIO`` with ``detail``. Call it before removing
    what was written (the space it holds is the evidence).

    >>> write_failure("/x/run.rrd", "Failed to create file: No space left (os error 28)")
    OSError(28, 'No space left on device')
    """
    if match := re.search(r"os error (\d+)", detail):
        code = int(match.group(1))
        return OSError(code, os.strerror(code), str(path))
    if (trouble := disk_trouble(path)) is not None:
        return trouble
    return OSError(errno.EIO, f"{os.strerror(errno.EIO)} ({detail})" if detail else
                   os.strerror(errno.EIO), str(path))
