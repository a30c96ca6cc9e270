"""What goes wrong with a bag: BagError, and DamagedFileError for a file that cannot be read to its end."""
from __future__ import annotations

import os
import pathlib


class BagError(RuntimeError):
    """A bag that cannot be written or read as asked."""


class DamagedFileError(BagError):
    """An .mcap file that cannot be read to its end: not MCAP, cut inside a record, or a record
    that does not parse, decompress or match its CRC. `offset`: the byte where reading stopped."""

    def __init__(self, file: os.PathLike | str, offset: int, reason: str):
        self.file = pathlib.Path(file)
        self.offset = int(offset)
        self.reason = reason
        super().__init__(f'{self.file}: {reason} (at byte {self.offset}); `capsubot recover` '
                         'keeps the messages before that point')
