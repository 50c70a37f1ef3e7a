"""Files written whole: a kill at any point leaves the old file or the new one, never half of one.

Every file the project writes goes through :func:`write_atomic`: the content goes to a temporary
file in the target's folder, is flushed to disk (``fsync``), renamed over the target (``os.replace``
is atomic) and the folder is flushed too, so that the rename itself survives a power cut. A file
that another library streams (a Foxglove scene) is written under a temporary name and made the
target with :func:`publish`, the same last three steps.
"""
from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any, BinaryIO, Callable


def write_atomic(path: str | Path, content: str | bytes | Callable[[BinaryIO], None]) -> Path:
    """Replace ``path`` with ``content`` (text as UTF-8, bytes, or a function that writes to a binary stream)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(temporary, "xb") as stream:
            if callable(content):
                content(stream)
            else:
                stream.write(content.encode() if isinstance(content, str) else content)
        return publish(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def save_torch(value: Any, path: str | Path) -> Path:
    """``torch.save(value)`` to ``path`` through :func:`write_atomic`."""
    import torch  # here: writing a JSON file must not import torch (``scl --help`` stays fast)

    return write_atomic(path, lambda stream: torch.save(value, stream))


def save_figure(figure: Any, path: str | Path, **options: Any) -> Path:
    """``figure.savefig`` to ``path`` through :func:`write_atomic` (the format from the suffix)."""
    return write_atomic(path, lambda stream: figure.savefig(stream, format=Path(path).suffix[1:] or "png", **options))


def publish(temporary: str | Path, path: str | Path) -> Path:
    """Make the finished file ``temporary`` (in ``path``'s folder) the file ``path``: fsync, rename,
    fsync of the folder."""
    _fsync(temporary)
    os.replace(temporary, path)
    _fsync(Path(path).parent)
    return Path(path)


def _fsync(path: str | Path) -> None:
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)
