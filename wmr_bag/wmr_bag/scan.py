"""Tolerant sequential reading of MCAP files: as much as is intact, and what went wrong.

The mcap library's readers expect a finished file (or stop with an exception at the first
defect). This scanner walks the data section record by record (opcode, length, body), opens
chunks (checking their CRC when one is stored), and stops at the first record that runs past
the end of the file or does not parse, recording a problem with its byte offset instead of
raising. It is what :mod:`.reader` falls back to and what :mod:`.recover` salvages with.
"""

from __future__ import annotations

import io
import os
import pathlib
import struct
from typing import Any, Iterator

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (Channel, Chunk, DataEnd, Footer, Header, Message, Metadata,
                          Schema, Statistics)
from mcap.stream_reader import breakup_chunk, CRCValidationError
from mcap.summary import Summary

MAGIC = b'\x89MCAP0\r\n'
_PARSERS: dict[int, Any] = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk, Opcode.DATA_END: DataEnd,
    Opcode.METADATA: Metadata, Opcode.STATISTICS: Statistics,
}


class McapScan:
    """Scan one MCAP file; iterate :meth:`messages` (file order), then read the results.

    Attributes (complete after a full iteration)
    ----------
    header : Header or None
    schemas, channels : dict[int, Schema], dict[int, Channel]
    metadata : list[Metadata]
    problems : list[str]
        Defects found, each with its byte offset.
    complete : bool
        True when the data section ended properly (a DataEnd record was reached).
    end_offset : int
        Offset just past the last intact record.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = pathlib.Path(path)
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[Metadata] = []
        self.problems: list[str] = []
        self.complete = False
        self.end_offset = 0
        self.message_count = 0

    def _problem(self, offset: int, text: str) -> None:
        self.problems.append(f'{self.path.name}: {text} at byte {offset}')

    def _inner(self, record, offset: int) -> Iterator[Message]:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Message):
            if record.channel_id not in self.channels:
                self._problem(offset, f'message on unknown channel {record.channel_id} skipped')
                return
            self.message_count += 1
            yield record

    def messages(self) -> Iterator[Message]:
        """Yield every intact message record in file order (chunks opened)."""
        try:
            size = self.path.stat().st_size
            stream = open(self.path, 'rb')
        except OSError as err:
            self._problem(0, f'cannot open ({err.strerror})')
            return
        with stream:
            if stream.read(8) != MAGIC:
                self._problem(0, 'not an MCAP file (bad magic)')
                return
            offset = 8
            self.end_offset = offset
            while True:
                head = stream.read(9)
                if len(head) == 0:
                    self._problem(offset, 'file ends without a DataEnd record (not finalised)')
                    return
                if len(head) < 9:
                    self._problem(offset, 'truncated record header')
                    return
                opcode, length = struct.unpack('<BQ', head)
                if length > size - offset - 9:
                    self._problem(offset, f'record (opcode 0x{opcode:02x}, {length} bytes) '
                                          'runs past the end of the file (truncated)')
                    return
                body = stream.read(length)
                record_offset = offset
                offset += 9 + length
                parser = _PARSERS.get(opcode)
                if opcode == Opcode.MESSAGE:
                    try:
                        record = Message.read(ReadDataStream(io.BytesIO(body)), length)
                    except (McapError, struct.error, ValueError) as err:
                        self._problem(record_offset, f'corrupt message record ({err})')
                        return
                elif parser is None:
                    self.end_offset = offset
                    continue      # message indexes, chunk indexes, ...: not needed
                else:
                    try:
                        record = parser.read(ReadDataStream(io.BytesIO(body)))
                    except (McapError, struct.error, ValueError, UnicodeDecodeError) as err:
                        self._problem(record_offset, f'corrupt record 0x{opcode:02x} ({err})')
                        return
                if isinstance(record, Header):
                    self.header = record
                elif isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except CRCValidationError:
                        self._problem(record_offset, 'chunk fails its CRC check; skipped')
                        self.end_offset = offset
                        continue
                    except (McapError, struct.error, ValueError, UnicodeDecodeError) as err:
                        self._problem(record_offset, f'corrupt chunk ({err}); skipped')
                        self.end_offset = offset
                        continue
                    for item in inner:
                        yield from self._inner(item, record_offset)
                elif isinstance(record, Metadata):
                    self.metadata.append(record)
                elif isinstance(record, (DataEnd, Footer)):
                    self.complete = True
                    self.end_offset = offset
                    return
                else:
                    yield from self._inner(record, record_offset)
                self.end_offset = offset

    def run(self) -> 'McapScan':
        """Scan the whole file (discarding the messages); return self."""
        for _ in self.messages():
            pass
        return self


def read_summary(path: str | os.PathLike) -> Summary | None:
    """Return the summary of a finalised MCAP file, or None if it has none or is damaged."""
    try:
        with open(path, 'rb') as stream:
            stream.seek(-8, os.SEEK_END)
            if stream.read(8) != MAGIC:
                return None
            stream.seek(0)
            summary = make_reader(stream).get_summary()
    except (OSError, McapError, struct.error, ValueError, UnicodeDecodeError, EOFError):
        return None
    if summary is None or summary.statistics is None:
        return None
    return summary
