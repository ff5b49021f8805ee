"""Content digests beside saved artifacts: nothing is loaded silently when its bytes changed."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from mbrl_cli.errors import UserError

META_NAME = "meta.json"


def file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_meta(data_file: Path, kind: str, **extra: Any) -> None:
    """`meta.json` beside `data_file`: its kind, digest and whatever else describes it."""
    meta = {"kind": kind, **extra, "sha256": file_digest(data_file)}
    (data_file.parent / META_NAME).write_text(json.dumps(meta, indent=2))


def locate_verified(path: Path, file_name: str, what: str) -> Path:
    """The data file of a saved folder (or the file itself), its digest checked when a
    `meta.json` records one; a missing file or a mismatch is a user error."""
    path = Path(path)
    data_file = path / file_name if path.is_dir() else path
    if not data_file.is_file():
        raise UserError(f"{what} not found: {data_file}")
    meta = data_file.parent / META_NAME
    if meta.is_file():
        recorded = json.loads(meta.read_text()).get("sha256")
        if recorded and recorded != file_digest(data_file):
            raise UserError(f"{what} {data_file}: content digest does not match {META_NAME}")
    return data_file
