"""Zip exports read in memory, with limits: nothing is ever extracted to disk.

A zip bomb cannot exhaust memory: the declared sizes are checked before anything is read,
every entry is read through a bounded read (a lying header stops at the limit), and an
entry that inflates more than :data:`MAX_RATIO` times its compressed size is refused. Entry
names are only compared with known file names; one that is absolute or climbs out (``..``)
is never read, and ``read_export`` refuses its zip.
"""

from __future__ import annotations

import io
import posixpath
import zipfile
import zlib
from dataclasses import dataclass

from phonepose.importers.common import ImportRefused

ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a local file header, or an empty zip's end record
MAX_ENTRIES = 2000  # entries in one zip
MAX_TOTAL_BYTES = 512 * 1024 * 1024  # bytes, the entries read from one zip, unpacked, in all
MAX_RATIO = 200  # unpacked / compressed bytes of one entry (sensor CSVs: 3–10)
RATIO_FLOOR_BYTES = 1024 * 1024  # bytes: entries smaller than this are not ratio-checked
MAX_NESTED = 4  # zips inside a zip (a pair of exports zipped together), one level deep
MIB = 1024 * 1024


def is_zip(data: bytes) -> bool:
    return data[:4] in ZIP_MAGIC


@dataclass(frozen=True)
class Entries:
    """The files of a zip: name (as in the zip, '/'-separated) → bytes."""

    files: dict[str, bytes]
    skipped: list[str]  # names left out (paths that climb out, folders)

    def by_basename(self, basename: str) -> tuple[str, bytes] | None:
        """The first file whose last path part is ``basename`` (case-insensitive)."""
        wanted = basename.lower()
        for name, data in self.files.items():
            if posixpath.basename(name).lower() == wanted:
                return name, data
        return None


def _safe(name: str) -> bool:
    parts = name.replace("\\", "/").split("/")
    return not (name.startswith(("/", "\\")) or ".." in parts or ":" in parts[0])


def read_zip(data: bytes, *, what: str = "the zip") -> Entries:
    """Every file of a zip in memory (see the module's docstring for the limits)."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except (zipfile.BadZipFile, ValueError, EOFError, OSError) as error:
        raise ImportRefused(f"{what} is not a readable zip ({error})") from None
    if len(infos) > MAX_ENTRIES:
        raise ImportRefused(f"{what} has {len(infos)} entries (at most {MAX_ENTRIES})")
    declared = sum(info.file_size for info in infos)
    if declared > MAX_TOTAL_BYTES:
        raise ImportRefused(
            f"{what} would unpack to {declared // MIB} MiB (at most {MAX_TOTAL_BYTES // MIB})"
        )
    files: dict[str, bytes] = {}
    skipped: list[str] = []
    budget = MAX_TOTAL_BYTES
    for info in infos:
        if info.is_dir():
            continue
        if not _safe(info.filename):
            skipped.append(info.filename)
            continue
        ratio = info.file_size // max(info.compress_size, 1)
        if info.file_size > RATIO_FLOOR_BYTES and ratio > MAX_RATIO:
            raise ImportRefused(
                f"{what}: {info.filename[:60]!r} inflates {ratio} times (a zip bomb?): "
                "import the export as the app wrote it"
            )
        try:
            with archive.open(info) as handle:
                content = handle.read(min(budget, info.file_size) + 1)
        except (
            zipfile.BadZipFile,
            zlib.error,  # damaged deflate data
            ValueError,
            EOFError,
            OSError,
            NotImplementedError,  # a compression method this Python lacks
        ) as error:
            raise ImportRefused(f"{what}: {info.filename[:60]!r} is unreadable ({error})") from None
        except RuntimeError as error:  # encrypted
            raise ImportRefused(f"{what}: {info.filename[:60]!r} is encrypted ({error})") from None
        if len(content) > info.file_size or len(content) > budget:
            raise ImportRefused(f"{what}: {info.filename[:60]!r} is larger than it says")
        budget -= len(content)
        files[info.filename] = content
    return Entries(files=files, skipped=skipped)
