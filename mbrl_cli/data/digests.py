"""What a saved artifact says about itself: content digests beside it, so nothing is loaded
silently when its bytes changed, and the format version of the code that wrote it."""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mbrl_cli import __version__
from mbrl_cli.errors import UserError, cause

META_NAME = "meta.json"
# The layout of saved models, actors and pipeline checkpoints. Raised whenever a change
# makes them stop loading into the classes of the code before: a file of another format
# is refused, naming both, instead of being patched up on load.
ARTIFACT_FORMAT = 2


def format_stamp() -> dict[str, Any]:
    return {"format": ARTIFACT_FORMAT, "mbrl_version": __version__}


def check_format(payload: Mapping[str, Any], what: str) -> None:
    """A UserError unless `payload` was written in this code's artifact format."""
    found = payload.get("format")
    if found == ARTIFACT_FORMAT:
        return
    writer = f"mbrl {payload['mbrl_version']}" if "mbrl_version" in payload else "an older mbrl"
    raise UserError(
        f"{what} was written by {writer} in artifact format {found or 1}; this mbrl "
        f"{__version__} reads format {ARTIFACT_FORMAT} only: make it again with this version"
    )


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


def check_archive(file: Path, what: str) -> None:
    """A torch checkpoint is a zip archive with a CRC per entry: a changed byte shows there
    even where no meta.json records a digest of the whole file."""
    try:
        with zipfile.ZipFile(file) as archive:
            damaged = archive.testzip()
    except (OSError, zipfile.BadZipFile, EOFError, ValueError) as exc:
        raise UserError(f"{what} {file} is not a readable checkpoint ({cause(exc, 120)})") from None
    if damaged is not None:
        raise UserError(f"{what} {file} is damaged: {damaged} fails its checksum")


def read_meta(meta: Path) -> dict[str, Any]:
    """A `meta.json`'s record; a file that is not a JSON object is a user error naming it."""
    try:
        record = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UserError(f"{meta} is not valid JSON ({cause(exc, 120)})") from None
    if not isinstance(record, dict):
        raise UserError(f"{meta} is not a JSON object")
    return record


def locate_verified(path: Path, file_name: str, what: str) -> Path:
    """The data file of a saved folder (or the file itself), its digest checked when a
    `meta.json` records one; a missing file or a mismatch is a user error."""
    path = Path(path)
    data_file = path / file_name if path.is_dir() else path
    if not data_file.is_file():
        raise UserError(f"{what} not found: {data_file}")
    meta = data_file.parent / META_NAME
    if meta.is_file():
        recorded = read_meta(meta).get("sha256")
        if recorded and recorded != file_digest(data_file):
            raise UserError(f"{what} {data_file}: content digest does not match {META_NAME}")
    return data_file
