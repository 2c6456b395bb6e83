"""An ``.rrd`` file read back: checked that it opens, and salvaged when it was cut short.

:func:`verify_rrd` reads every chunk of a file and raises one :class:`RecordingError` naming
the damage; :func:`repair_rrd` walks a possibly truncated file frame by frame and writes the
whole chunks anew, with a footer and the blueprint (``gridswarm recover``). The reading and
writing themselves are :mod:`gridswarm.recording.rrd.writer`'s, the one module that calls Rerun:
this one judges what they find.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from gridswarm.exceptions import RecordingError
from gridswarm.files import distinct_output
from gridswarm.recording.rrd.writer import read_chunks, rewrite_chunks

__all__ = ["repair_rrd", "verify_rrd"]

log = logging.getLogger(__name__)


def verify_rrd(path: str | os.PathLike[str]) -> None:
    """Check that ``path`` opens as a Rerun recording; raise RecordingError naming the problem."""
    p = Path(path)
    _check_input(p)
    try:
        if read_chunks(p) is None:
            raise RecordingError(f"{p}: no recording in this .rrd")
    except RecordingError:
        raise
    except Exception as exc:  # the reader raises its own types for every kind of damage
        raise RecordingError(f"{p}: not a readable .rrd ({_first_line(exc)})") from exc


def repair_rrd(
    path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *, force: bool = False
) -> tuple[Path, int]:
    """Salvage every whole chunk of a (possibly truncated) ``.rrd`` into a valid file.

    The file is walked frame by frame (a 12-byte stream header, then frames of a 16-byte
    header and a payload); a frame cut short by the end of the file and everything after it
    are left out, the rest is read back and written anew with a footer and the blueprint.

    Parameters
    ----------
    path : path-like
        The damaged file.
    out : path-like or None
        Where to write; default ``<stem>.recovered.rrd`` beside ``path``.
    force : bool
        Overwrite ``out`` if it exists.

    Returns
    -------
    (pathlib.Path, int)
        The file written and the number of chunks it holds.
    """
    src = Path(path)
    _check_input(src)
    dst = distinct_output(out if out is not None else src.with_name(src.stem + ".recovered.rrd"),
                          src)
    if dst.exists() and not force:
        raise RecordingError(f"{dst}: already exists (use --force to overwrite)")
    data = src.read_bytes()
    if data[:4] != _RRD_MAGIC:
        raise RecordingError(f"{src}: not an .rrd file")
    whole = _complete_prefix(data)
    tmp_in = dst.with_name(dst.name + ".in")
    tmp = dst.with_name(dst.name + ".part")
    try:
        tmp_in.write_bytes(data[:whole])
        n = rewrite_chunks(tmp_in, tmp, dst)
        if n is None:
            raise RecordingError(f"{src}: no recording in the readable part")
        if n == 0:
            raise RecordingError(f"{src}: no readable chunk")
        os.replace(tmp, dst)
    except (RecordingError, OSError):  # ours, or the disk's (full, read-only): as they are
        raise
    except Exception as exc:  # the reader's own error types
        raise RecordingError(f"{src}: cannot salvage ({_first_line(exc)})") from exc
    finally:
        tmp_in.unlink(missing_ok=True)
        tmp.unlink(missing_ok=True)
    return dst, n


# --------------------------------------------------------------------------------------------


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


_RRD_MAGIC = b"RRF2"
_STREAM_HEADER = 12
_FRAME_HEADER = 16


def _complete_prefix(data: bytes) -> int:
    """Length of the longest prefix of ``data`` made of whole frames (see :func:`repair_rrd`).

    >>> import struct
    >>> one = struct.pack("<QQ", 2, 3) + b"abc"
    >>> _complete_prefix(b"RRF2" + bytes(8) + one + one[:-1])
    31
    """
    import struct

    off, end = 0, len(data)
    while off < end:
        if data[off : off + 4] == _RRD_MAGIC:  # a stream header (files may be concatenated)
            if off + _STREAM_HEADER > end:
                break
            off += _STREAM_HEADER
            continue
        if off + _FRAME_HEADER > end:
            break
        kind, length = struct.unpack_from("<QQ", data, off)
        if kind > 16 or off + _FRAME_HEADER + length > end:
            break
        off += _FRAME_HEADER + length
    return off


def _check_input(p: Path) -> None:
    if not p.exists():
        raise RecordingError(f"{p}: no such file")
    if not p.is_file():
        raise RecordingError(f"{p}: not a file")
    if p.stat().st_size == 0:
        raise RecordingError(f"{p}: empty file")
