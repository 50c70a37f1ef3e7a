"""JSON output files: results written with NaN/inf as null, so every JSON reader accepts them."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from scl_framework.core.atomic import write_atomic


def json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: str | Path | None, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON (NaN/inf as null) to ``path``, if one is given."""
    if path is None:
        return
    write_atomic(path, json.dumps(json_safe(data), indent=2) + "\n")


