"""Reading a user's JSON file with one-line errors that name the file and what it should be."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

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
