"""A chunked, indexed MCAP writer with a cheap per-message path (the run log's writer).

``mcap.writer.Writer`` builds a ``Message`` dataclass per message and writes each field through a
``BytesIO`` with one ``struct.pack`` per field (about ten Python calls a message): at the run log's rates
(500 messages per simulated second for three robots) that was a fifth of the loop. This writer appends a
message to the open chunk with one ``struct.pack`` of the record header and one ``bytearray`` append, and
keeps the chunk's message index as plain lists; chunks, indexes and the summary section are written with
``mcap``'s own record classes, so the file is the same MCAP that ``mcap.writer.Writer`` writes with its
defaults: zstd chunks with CRCs and message indexes, schemas and channels inside the chunks (a truncated
file stays readable chunk by chunk) and repeated in the summary, statistics, chunk indexes, summary
offsets, footer CRC.
"""

from __future__ import annotations

import queue
import struct
import threading
import zlib
from typing import IO, Any

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.well_known import MessageEncoding, SchemaEncoding

MAGIC = b"\x89MCAP0\r\n"
#: opcode (1), record length (8), channel id (2), sequence (4), log time (8), publish time (8)
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_OP = int(Opcode.MESSAGE)
_INDEX_OP = int(Opcode.MESSAGE_INDEX)


class McapWriter:
    """Chunked MCAP on a binary stream; :meth:`add_message` is the hot path.

    Args:
        stream: a binary file opened for writing (the writer does not close it).
        chunk_size: a chunk is compressed and written once its uncompressed records exceed this [bytes].
        library: the header's library string.
        threaded: compress and write the chunks on a worker thread (zstd releases the GIL), so the
            caller's thread only appends messages; :meth:`finish` waits for it. Off: all on this thread.
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 256 * 1024, library: str = "",
                 threaded: bool = False) -> None:
        self._stream = stream
        self._chunk_size = int(chunk_size)
        self._compressor = zstandard.ZstdCompressor()
        self._buf = bytearray()
        self._index: dict[int, list[int]] = {}  # channel → [log_time, offset, log_time, offset, ...]
        self._chunk_start = self._chunk_end = 0
        self._chunk_messages = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time = self._end_time = 0
        self._offset = 0
        self._crc = 0
        self._finished = False
        rb = RecordBuilder()
        Header(profile="", library=library).write(rb)
        self._out(MAGIC + rb.end())
        self._error: BaseException | None = None
        self._queue: queue.SimpleQueue[Any] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._work, name="mcap-writer", daemon=True)
            self._thread.start()

    def _out(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)
        self._crc = zlib.crc32(data, self._crc)

    def _record(self, record: Schema | Channel) -> None:
        rb = RecordBuilder()
        record.write(rb)
        self._buf += rb.end()

    def register_schema(self, name: str, data: bytes, encoding: str = SchemaEncoding.JSONSchema) -> int:
        """A new schema (its record goes into the open chunk); its id."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def register_channel(self, topic: str, schema_id: int, message_encoding: str = MessageEncoding.JSON) -> int:
        """A new channel (its record goes into the open chunk); its id."""
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata={})
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._record(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        """One message (publish time = log time [ns]) into the open chunk; the chunk is written when full."""
        buf = self._buf
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        index += (log_time, len(buf))
        buf += _MESSAGE.pack(_MESSAGE_OP, 22 + len(data), channel_id, sequence, log_time, log_time)
        buf += data
        if self._chunk_messages:
            if log_time < self._chunk_start:
                self._chunk_start = log_time
            if log_time > self._chunk_end:
                self._chunk_end = log_time
        else:
            self._chunk_start = self._chunk_end = log_time
        self._chunk_messages += 1
        if len(buf) > self._chunk_size:
            self._finalize_chunk()

    def _finalize_chunk(self) -> None:
        """Hand the open chunk to the writing side (the worker thread, or this thread) and start a new one."""
        if self._error is not None:
            raise RuntimeError(f"the MCAP writer thread failed: {self._error!r}") from self._error
        if not self._chunk_messages:
            return
        job = (bytes(self._buf), self._index, self._chunk_start, self._chunk_end, self._chunk_messages)
        self._buf = bytearray()
        self._index = {}
        self._chunk_messages = 0
        if self._queue is not None:
            self._queue.put(job)
        else:
            self._write_chunk(job)

    def _work(self) -> None:
        """The worker thread: compress and write each chunk handed over, flush on request, stop on None."""
        queue = self._queue
        assert queue is not None
        while True:
            job = queue.get()
            if job is None:
                return
            if self._error is not None:
                if isinstance(job, threading.Event):
                    job.set()
                continue  # drain: the main thread raises the stored error
            try:
                if isinstance(job, threading.Event):  # a flush: everything handed over before it is written
                    try:
                        self._stream.flush()
                    finally:
                        job.set()
                else:
                    self._write_chunk(job)
            except BaseException as exc:  # kept for the main thread (raised at its next flush / finish)
                self._error = exc

    def _write_chunk(self, job: tuple[bytes, dict[int, list[int]], int, int, int]) -> None:
        raw, chunk_index, start, end, count = job
        compressed = self._compressor.compress(raw)
        rb = RecordBuilder()
        Chunk(compression="zstd", data=compressed, message_start_time=start, message_end_time=end,
              uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw)).write(rb)
        chunk_record = rb.end()
        chunk_offset = self._offset
        self._out(chunk_record)
        index_offsets: dict[int, int] = {}
        parts = []
        at = self._offset
        for cid, flat in chunk_index.items():
            # MessageIndex record: opcode, length, channel id, records' byte length, (log time, offset)...
            n = len(flat)
            index_offsets[cid] = at
            part = struct.pack(f"<BQHI{n}Q", _INDEX_OP, 6 + 8 * n, cid, 8 * n, *flat)
            parts.append(part)
            at += len(part)
            self._counts[cid] += n // 2
        index_data = b"".join(parts)
        self._out(index_data)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=len(chunk_record), message_index_offsets=index_offsets,
            message_index_length=len(index_data), compression="zstd", compressed_size=len(compressed),
            uncompressed_size=len(raw)))
        if self._message_count:
            self._start_time = min(self._start_time, start)
            self._end_time = max(self._end_time, end)
        else:
            self._start_time, self._end_time = start, end
        self._message_count += count

    def flush(self) -> None:
        """Write the open chunk (if it holds a message) and flush the stream. With the worker thread this
        waits until the worker has written every chunk handed over so far (a process that dies after
        ``flush`` returns keeps them all); between flushes at most the chunks still queued are lost."""
        self._finalize_chunk()
        if self._queue is not None and self._thread is not None and self._thread.is_alive():
            done = threading.Event()
            self._queue.put(done)
            done.wait()
            if self._error is not None:
                raise RuntimeError(f"the MCAP writer thread failed: {self._error!r}") from self._error
        else:
            self._stream.flush()

    def finish(self) -> None:
        """Write the last chunk, the data end, the summary section and the footer (the stream stays open)."""
        if self._finished:
            return
        self._finished = True
        try:
            self._finalize_chunk()
        finally:
            if self._thread is not None:
                assert self._queue is not None
                self._queue.put(None)
                self._thread.join()
                self._thread = None
        if self._error is not None:
            raise RuntimeError(f"the MCAP writer thread failed: {self._error!r}") from self._error
        # schema/channel records not followed by any message are still in the open buffer: an empty chunk
        # would be skipped, so they go straight into the data section (valid MCAP outside a chunk)
        if self._buf:
            self._out(bytes(self._buf))
            self._buf = bytearray()
        rb = RecordBuilder()
        DataEnd(data_section_crc=self._crc).write(rb)
        self._out(rb.end())
        summary_start = self._offset
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list) -> None:
            if not records:
                return
            g0 = sb.count
            for r in records:
                r.write(sb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + g0,
                                         group_length=sb.count - g0))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0, metadata_count=0,
            chunk_count=len(self._chunk_indexes), message_start_time=self._start_time,
            message_end_time=self._end_time,
            channel_message_counts={k: v for k, v in self._counts.items() if v})])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start if summary else 0,
                                     summary_offset_start), crc)
        rb = RecordBuilder()
        Footer(summary_start=summary_start if summary else 0, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(rb)
        self._stream.write(summary)
        self._stream.write(rb.end() + MAGIC)
        self._stream.flush()
