"""Outputs written whole or not at all: into a temporary sibling, renamed into place once complete.

An interrupted writer leaves only a `.tmp` sibling, never a file or folder that DVC or the next stage
could take for complete; the next run removes it and starts again.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_dir(out: Path | str) -> Iterator[Path]:
    """An empty folder beside `out` to write into; on success it replaces `out` whole, on an error it goes."""
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(out, ignore_errors=True)
    os.replace(tmp, out)


@contextmanager
def atomic_file(path: Path | str) -> Iterator[Path]:
    """A path beside `path` (its name + `.tmp`) to write to; renamed to `path` on success, removed on an error.

    The temporary name keeps the file's own name in front: torch.save names its archive after it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def write_text(path: Path | str, text: str) -> None:
    with atomic_file(path) as tmp:
        tmp.write_text(text)
