"""Reading a user's JSON file with one-line errors that name the file and what it should be, and
writing an output file atomically."""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from vinejax.errors import InputError, VinejaxError


def read_json(path: str | Path, what: str, *, error: type[VinejaxError] = InputError,
              hint: str = "") -> Any:
    """Parse the JSON file ``path``.

    Args:
        path: the file.
        what: what the file should be, for messages (e.g. ``"calibration file"``).
        error: the exception type raised (a :class:`VinejaxError` subclass).
        hint: appended to the invalid-JSON message, e.g. what to do about it.

    Raises:
        error: missing file, a folder, unreadable, or not valid JSON.
    """
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise error(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{p}: is a folder, not a {what}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"{p}: not valid JSON ({e})" + (f"; {hint}" if hint else "")) from None
    except OSError as e:
        raise error(f"{p}: cannot read the {what} ({e.strerror})") from None


@contextmanager
def atomic_write(path: str | Path, newline: str | None = None) -> Iterator[IO[str]]:
    """A text file to write ``path`` through, so that a reader sees the old file or the whole new
    one: a temporary file with a unique name beside it (``.<name>.<random>.tmp``), flushed to disk
    and renamed onto ``path`` when the block ends, removed if it fails, so neither a half-written
    ``path`` nor someone else's ``<name>.tmp`` is ever touched. The file gets the mode a plain
    ``open(path, "w")`` gives (0o666 less the umask; ``tempfile.mkstemp`` would make it 0o600)."""
    p = Path(path)
    while True:
        tmp = p.with_name(f".{p.name}.{secrets.token_hex(8)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)   # the kernel applies the umask
            break
        except FileExistsError:   # pragma: no cover - 64 random bits
            continue
    try:
        with os.fdopen(fd, "w", newline=newline) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through :func:`atomic_write`."""
    with atomic_write(path) as fh:
        fh.write(text)
