"""Reading JSON input files with errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from vln3d.errors import DataError


def read_json(path: Path, missing: str) -> Any:
    """The parsed file; a DataError saying ``missing`` when it does not exist, or naming the file
    when it cannot be read or parsed."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DataError(missing) from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: not readable JSON ({e})") from None
