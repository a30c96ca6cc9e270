"""The records of one .mcap file read one by one, for files without a summary (a recorder that was
killed) and for salvaging damaged ones; DamagedFileError where a file cannot be read on."""
from __future__ import annotations

import io
import os
import pathlib
import struct
import zlib
from collections.abc import Iterator
from typing import Any

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import CRCValidationError

from .errors import DamagedFileError

MCAP_MAGIC = b'\x89MCAP0\r\n'
_RECORD_HEAD = struct.Struct('<BQ')
_RECORD_TYPES: dict[int, Any] = {  # opcode -> the mcap record class that reads it
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message, Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset, Opcode.DATA_END: DataEnd,
}
_CHUNK_RECORD_TYPES = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)
READ_ERRORS = (McapError, CRCValidationError, zstandard.ZstdError, struct.error, EOFError,
               UnicodeDecodeError, ValueError, KeyError, IndexError)
"""What the mcap readers raise on a damaged file."""


def _parse(file: pathlib.Path, offset: int, opcode: int, body: bytes):
    """The record of `opcode` in `body`; DamagedFileError if it does not parse to its length."""
    stream = ReadDataStream(io.BytesIO(body))
    kind = _RECORD_TYPES[opcode]
    try:
        record = kind.read(stream, len(body)) if kind is Message else kind.read(stream)
    except READ_ERRORS as error:
        raise DamagedFileError(file, offset, f'{Opcode(opcode).name.lower()} record does not '
                                             f'parse ({error!r})') from None
    if stream.count > len(body):
        raise DamagedFileError(file, offset, f'{Opcode(opcode).name.lower()} record is longer '
                                             'than its length field says')
    return record


def _chunk_records(file: pathlib.Path, offset: int, chunk: Chunk) -> Iterator:
    """The schemas, channels and messages inside a chunk, decompressed and CRC-checked."""
    try:
        if chunk.compression == 'zstd':
            data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        elif chunk.compression == '':
            data = chunk.data
        else:
            import lz4.frame
            data = lz4.frame.decompress(chunk.data)
    except (ImportError, zstandard.ZstdError, RuntimeError, ValueError) as error:
        raise DamagedFileError(file, offset, f'chunk does not decompress ({error!r})') from None
    if len(data) != chunk.uncompressed_size:
        raise DamagedFileError(file, offset, f'chunk holds {len(data)} bytes, its record says '
                                             f'{chunk.uncompressed_size}')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise DamagedFileError(file, offset, 'chunk fails its CRC')
    position = 0
    while position < len(data):
        if position + _RECORD_HEAD.size > len(data):
            raise DamagedFileError(file, offset, 'chunk ends inside a record header')
        opcode, length = _RECORD_HEAD.unpack_from(data, position)
        end = position + _RECORD_HEAD.size + length
        if opcode not in _CHUNK_RECORD_TYPES or end > len(data):
            raise DamagedFileError(file, offset, f'chunk holds a damaged record at its byte {position}')
        yield _parse(file, offset, opcode, data[position + _RECORD_HEAD.size:end])
        position = end


class Scanner:
    """The records of one .mcap file in order, read sequentially (files without summary).

    Yields Schema, Channel, Message and Metadata records (chunks opened) and a Footer at the
    end of a closed file. A file that simply ends after a whole record (a writer killed between
    writes) is read to its end. On anything else DamagedFileError is raised, or, with
    `salvage`, scanning stops there and `damage` holds the error.
    """

    def __init__(self, file: pathlib.Path, salvage: bool = False):
        self.file = file
        self.salvage = salvage
        self.damage: DamagedFileError | None = None
        self.closed = False

    def records(self) -> Iterator:
        try:
            yield from self._records()
        except DamagedFileError as error:
            if not self.salvage:
                raise
            self.damage = error

    def _records(self) -> Iterator:
        file = self.file
        size = os.path.getsize(file)
        with open(file, 'rb') as stream:
            if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise DamagedFileError(file, 0, 'not an MCAP file (it does not start with the MCAP '
                                                'magic bytes)' if size else 'empty file, not an MCAP file')
            offset = len(MCAP_MAGIC)
            while offset < size:
                head = stream.read(_RECORD_HEAD.size)
                if len(head) < _RECORD_HEAD.size:
                    raise DamagedFileError(file, offset, 'the file ends inside a record header: it was cut')
                opcode, length = _RECORD_HEAD.unpack(head)
                if opcode not in _RECORD_TYPES:
                    raise DamagedFileError(file, offset, f'no MCAP record here (opcode 0x{opcode:02x})')
                if offset == len(MCAP_MAGIC) and opcode != Opcode.HEADER:
                    raise DamagedFileError(file, offset, 'the first record is not an MCAP header')
                left = size - offset - _RECORD_HEAD.size
                if length > left:
                    raise DamagedFileError(file, offset, f'the file ends inside a {Opcode(opcode).name.lower()} '
                                                         f'record ({length} bytes, {left} left): it was cut')
                record = _parse(file, offset, opcode, stream.read(length))
                if isinstance(record, Chunk):
                    yield from _chunk_records(file, offset, record)
                elif isinstance(record, (Schema, Channel, Message, Metadata)):
                    yield record
                offset += _RECORD_HEAD.size + length
                if isinstance(record, Footer):
                    if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                        raise DamagedFileError(file, offset, 'no MCAP magic after the footer: it was cut')
                    offset += len(MCAP_MAGIC)
                    if offset != size:
                        raise DamagedFileError(file, offset, f'{size - offset} bytes after the end of the file')
                    self.closed = True
                    yield record
                    return
