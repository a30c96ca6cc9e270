"""check_bag: can every file of a bag be read to its end, and what is readable but incomplete."""
from __future__ import annotations

import dataclasses
import os
import pathlib

from mcap.records import Message

from .metadata import METADATA_FILE, read_metadata
from .reader import bag_files, being_written, has_summary
from .scanner import Scanner


@dataclasses.dataclass
class FileCheck:
    """One file of a bag: closed whole (summary) or not; messages read from an unclosed one;
    being_written: a writer (a recorder still running) holds it open."""

    path: pathlib.Path
    closed: bool
    messages: int | None = None
    being_written: bool = False


@dataclasses.dataclass
class BagCheck:
    """What check_bag found: the files, and warnings about what is readable but incomplete."""

    files: list[FileCheck]
    warnings: list[str]

    @property
    def being_written(self) -> list[pathlib.Path]:
        """The files a recorder still writes: what they hold is not the whole experiment yet."""
        return [check.path for check in self.files if check.being_written]

    def still_open_error(self) -> str:
        """'' when no file is being written, else why the bag cannot be analysed yet."""
        if not self.being_written:
            return ''
        names = ', '.join(str(p) for p in self.being_written)
        return (f'{names} is still being recorded (a recorder holds it open): stop the recording '
                'first (Ctrl-C in the terminal of `capsubot up --record` or `capsubot record`), '
                'then read the closed bag')


def check_bag(path: os.PathLike | str) -> BagCheck:
    """Check that every file of a bag can be read to its end; raise BagError if not.

    Closed files (footer and summary) are checked through their summary; files that were
    not closed are scanned record by record (DamagedFileError at the first damage).
    Warnings: files not closed (read by scanning: a killed recorder, or one still writing:
    `being_written`), a bag directory without metadata.yaml.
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
        writing = being_written(file)
        checks.append(FileCheck(file, scanner.closed, count, writing))
        if writing:
            warnings.append(f'{file} is still being recorded: read up to its last flush, '
                            f'{count} messages so far')
        elif not scanner.closed:
            warnings.append(f'{file} was not closed (recorder killed or power lost): read by '
                            f'scanning, {count} messages up to its end; `capsubot recover '
                            f'{path}` makes it whole')
    return BagCheck(checks, warnings)
