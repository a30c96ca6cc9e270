"""check_bag: can every file of a bag be read to its end, and what is readable but incomplete."""
from __future__ import annotations

import dataclasses
import os
import pathlib

from mcap.records import Message

from .metadata import METADATA_FILE, read_metadata
from .reader import bag_files, has_summary
from .scanner import Scanner


@dataclasses.dataclass
class FileCheck:
    """One file of a bag: closed whole (summary) or not; messages read from an unclosed one."""

    path: pathlib.Path
    closed: bool
    messages: int | None = None


@dataclasses.dataclass
class BagCheck:
    """What check_bag found: the files, and warnings about what is readable but incomplete."""

    files: list[FileCheck]
    warnings: list[str]


def check_bag(path: os.PathLike | str) -> BagCheck:
    """Check that every file of a bag can be read to its end; raise BagError if not.

    Closed files (footer and summary) are checked through their summary; files that were
    not closed are scanned record by record (DamagedFileError at the first damage).
    Warnings: files not closed (read by scanning: a killed recorder), a bag directory
    without metadata.yaml.
    """
    path = pathlib.Path(path)
    files = bag_files(path)
    checks: list[FileCheck] = []
    warnings: list[str] = []
    if path.is_dir() and read_metadata(path) is None:
        warnings.append(f'{path} has no {METADATA_FILE} (the recorder did not close the bag)')
    for file in files:
        if has_summary(file):
            checks.append(FileCheck(file, True))
            continue
        scanner = Scanner(file)
        count = sum(1 for record in scanner.records() if isinstance(record, Message))
        checks.append(FileCheck(file, scanner.closed, count))
        if not scanner.closed:
            warnings.append(f'{file} was not closed (recorder killed or power lost): read by '
                            f'scanning, {count} messages up to its end; `capsubot recover '
                            f'{path}` makes it whole')
    return BagCheck(checks, warnings)
