"""Reading a user's JSON file with one-line errors that name the file and what it should be, and
writing an output file atomically."""

from __future__ import annotations

import json
import os
import tempfile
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
    """A text file to write ``path`` through: a temporary file with a unique name beside it
    (``.<name>.<random>.tmp``), renamed onto ``path`` when the block ends and removed if it
    fails, so neither a half-written ``path`` nor someone else's ``<name>.tmp`` is ever touched."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline=newline) as fh:
            yield fh
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
