"""Writing and reading the graph's MCAP recordings (pure, no rclpy).

:class:`RecordingWriter` writes what the recorder node receives: profile ``ros2``, one schema per
message type (encoding ``ros2msg``, the complete definition rosbag2 would write), one channel per
topic (message encoding ``cdr``), messages in zstd-compressed chunks, and on :meth:`close` the
summary and indexes. :class:`Recording` reads a recording back, also one whose writer was killed.

Durability: a chunk is closed when its uncompressed size exceeds ``chunk_size_bytes``
(:data:`CHUNK_SIZE_BYTES`, 256 KiB) or ``flush_interval_s`` (:data:`FLUSH_INTERVAL_S`, 1 s) after
its first message, whichever comes first, and every closed chunk goes to the operating system at
once (no user-space buffer). Killing the writing process (SIGKILL) therefore loses only the open
chunk: at most 256 KiB and one second of messages (the graph at ``run --rate 10`` fills 256 KiB
in about 0.5 s). The file then has no summary; Foxglove, ``mcap recover``, the ``mcap``
library's non-seeking reader (until its ``EndOfFile``) and :class:`Recording` (linearly, up to
the last complete record, also if the kill tore the last chunk) read it; ``rosbags`` needs the
footer and reads the copy :func:`recover` writes. :meth:`RecordingWriter.close` (the recorder
does it on SIGINT / SIGTERM) loses nothing.
"""

from __future__ import annotations

import io
import struct
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Literal, cast

from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter

from hdagap_bringup.mcap_schemas import ros2msg_definition

CHUNK_SIZE_BYTES = 256 * 1024
"""Uncompressed size past which a chunk is closed (the most a SIGKILL can lose)."""

FLUSH_INTERVAL_S = 1.0
"""Wall time after a chunk's first message past which the chunk is closed."""

MAGIC = b"\x89MCAP0\r\n"
_RECORD_PREFIX = struct.Struct("<BQ")  # opcode, body length
_FOOTER_LENGTH = 20  # summary start, summary offset start (u64 each), summary CRC (u32)

Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class _UnbufferedFile(io.BufferedIOBase):
    """A write-only file with no user-space buffer.

    The MCAP writer buffers the open chunk itself and hands over whole records; writing them
    straight to the OS means a closed chunk survives a SIGKILL of this process.
    """

    def __init__(self, path: Path) -> None:
        super().__init__()
        self._raw = open(path, "wb", buffering=0)  # noqa: SIM115 - closed by close()
        self.bytes_written = 0

    def writable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while done < len(view):
            done += self._raw.write(view[done:])
        self.bytes_written += done
        return done

    def tell(self) -> int:
        return self.bytes_written

    def close(self) -> None:
        self._raw.close()
        super().close()


class RecordingWriter:
    """An MCAP file being recorded: topics registered up front, raw CDR messages appended.

    Args:
        path: the ``.mcap`` file to create (its directory must exist).
        chunk_size_bytes: close a chunk past this uncompressed size.
        flush_interval_s: close a chunk this long after its first message.
        compression: chunk compression.
        monotonic: the clock of ``flush_interval_s``, seconds (tests inject their own).

    Raises:
        OSError: the file cannot be created.
        ValueError: a non-positive chunk size or flush interval.
    """

    def __init__(
        self,
        path: Path,
        *,
        chunk_size_bytes: int = CHUNK_SIZE_BYTES,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        compression: Compression = "zstd",
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if chunk_size_bytes <= 0 or flush_interval_s <= 0:
            raise ValueError(
                f"chunk_size_bytes ({chunk_size_bytes}) and flush_interval_s "
                f"({flush_interval_s}) must be positive"
            )
        self.path = path
        self._file = _UnbufferedFile(path)
        self._mcap = McapWriter(
            cast(IO[Any], self._file),
            chunk_size=chunk_size_bytes,
            compression=_COMPRESSION[compression],
        )
        self._mcap.start(profile=Profile.ROS2, library=f"hdagap recorder ({LIBRARY_IDENTIFIER})")
        self._flush_interval_s = flush_interval_s
        self._monotonic = monotonic
        self._chunk_opened_at: float | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self.message_counts: dict[str, int] = {}
        self._closed = False

    def add_topic(self, topic: str, type_name: str, definition: str | None = None) -> None:
        """Register a topic (and its type's schema, once per type) before writing to it.

        Args:
            topic: the channel's topic name.
            type_name: ``pkg/msg/Name``.
            definition: the complete ``ros2msg`` definition; by default built from the installed
                ``.msg`` files with :func:`~hdagap_bringup.mcap_schemas.ros2msg_definition`.

        Raises:
            ValueError: the topic is registered already.
            MessageDefinitionNotFoundError: the type's definition is not installed.
        """
        if topic in self._channel_ids:
            raise ValueError(f"topic {topic} is registered already")
        if type_name not in self._schema_ids:
            text = definition if definition is not None else ros2msg_definition(type_name)
            self._schema_ids[type_name] = self._mcap.register_schema(
                type_name, SchemaEncoding.ROS2, text.encode()
            )
        self._channel_ids[topic] = self._mcap.register_channel(
            topic, MessageEncoding.CDR, self._schema_ids[type_name]
        )
        self.message_counts[topic] = 0

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one serialised message.

        Args:
            topic: a registered topic.
            data: the CDR bytes as received.
            log_time_ns: receipt time, nanoseconds.
            publish_time_ns: the message's own stamp where it has one, nanoseconds.

        Raises:
            KeyError: the topic was not registered.
        """
        written_before = self._file.bytes_written
        sequence = self.message_counts[topic]
        self._mcap.add_message(
            channel_id=self._channel_ids[topic],
            log_time=log_time_ns,
            data=data,
            publish_time=publish_time_ns,
            sequence=sequence,
        )
        self.message_counts[topic] = sequence + 1
        if self._file.bytes_written != written_before:
            self._chunk_opened_at = None  # the writer closed the chunk on size, this message in it
        elif self._chunk_opened_at is None:
            self._chunk_opened_at = self._monotonic()
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Close the open chunk if it is older than ``flush_interval_s``; call it when idle too."""
        opened = self._chunk_opened_at
        if opened is not None and self._monotonic() - opened >= self._flush_interval_s:
            self._mcap.flush()
            self._chunk_opened_at = None

    def close(self) -> None:
        """Write the open chunk, the summary and the indexes, and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.finish()
        finally:
            self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(frozen=True)
class RecordedMessage:
    """One message of a recording, still serialised."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


class _BoundedReader(io.RawIOBase):
    """The first ``limit`` bytes of a binary file, as a stream."""

    def __init__(self, stream: io.BufferedReader, limit: int) -> None:
        super().__init__()
        self._stream = stream
        self._left = limit

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")[: self._left]
        n = self._stream.readinto(view)
        self._left -= n
        return n


class Recording:
    """An MCAP recording opened for reading, tolerant of a writer that was killed.

    A complete file (ending in a footer) is read through its summary and index, messages in
    log-time order. A file without one (the recorder was SIGKILLed) is read linearly up to its
    last complete record, messages in file order (= receipt order for this project's recorder);
    :attr:`complete` is then ``False`` and :attr:`recovered_bytes` says how much was usable.

    Args:
        path: the ``.mcap`` file.

    Raises:
        McapError: the file is not MCAP (bad magic, or shorter than the magic).
        OSError: the file cannot be read.

    Attributes:
        path: the file.
        complete: whether the file was closed properly.
        recovered_bytes: length of the readable prefix (the file size when complete).
        topics: topic -> ``pkg/msg/Name``, every channel of the file.
        definitions: ``pkg/msg/Name`` -> the schema's (``ros2msg``) definition text.
        message_counts: topic -> number of readable messages.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.recovered_bytes, self.complete = _readable_prefix(path)
        self.topics: dict[str, str] = {}
        self.definitions: dict[str, str] = {}
        self.message_counts: dict[str, int] = {}
        summary = None
        if self.complete:
            with path.open("rb") as stream:
                summary = make_reader(stream).get_summary()
        self._indexed = summary is not None
        if summary is not None:
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            for channel in summary.channels.values():
                self._add_channel(channel, summary.schemas.get(channel.schema_id))
                self.message_counts[channel.topic] = counts.get(channel.id, 0)
            return
        for message in self.messages():  # also fills self.topics and self.definitions
            self.message_counts[message.topic] = self.message_counts.get(message.topic, 0) + 1
        for topic in self.topics:
            self.message_counts.setdefault(topic, 0)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Iterate the messages, optionally of some topics only.

        Args:
            topics: topic names to keep; ``None`` keeps all.
        """
        wanted = None if topics is None else set(topics)
        with self.path.open("rb") as stream:
            if self._indexed:
                for schema, channel, message in make_reader(stream).iter_messages(
                    topics=wanted, log_time_order=True
                ):
                    yield _recorded(schema, channel, message)
                return
            yield from self._linear_messages(stream, wanted)

    def _linear_messages(
        self, stream: io.BufferedReader, wanted: set[str] | None
    ) -> Iterator[RecordedMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        reader = StreamReader(_BoundedReader(stream, self.recovered_bytes))
        records = reader.records
        while True:
            try:
                record = next(records)
            except (StopIteration, EndOfFile):
                return
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
                self._add_channel(record, schemas.get(record.schema_id))
            elif isinstance(record, Message):
                channel = channels[record.channel_id]
                if wanted is None or channel.topic in wanted:
                    yield _recorded(schemas.get(channel.schema_id), channel, record)

    def _add_channel(self, channel: Channel, schema: Schema | None) -> None:
        self.topics[channel.topic] = _type_name(schema)
        if schema is not None:
            self.definitions[schema.name] = schema.data.decode()


def recover(source: Path, destination: Path) -> Recording:
    """Copy what a (killed) recording holds into a new, properly closed file.

    The copy has a summary and indexes, so every MCAP tool reads it, as ``mcap recover`` would
    make it. Schemas are copied as they were recorded; channels without one are left out.

    Args:
        source: the recording, closed or not.
        destination: the file to write.

    Returns:
        The source as read (``complete`` says whether it needed recovering).
    """
    recording = Recording(source)
    copied = {t: n for t, n in recording.topics.items() if n in recording.definitions}
    with RecordingWriter(destination) as writer:
        for topic, type_name in copied.items():
            writer.add_topic(topic, type_name, recording.definitions[type_name])
        for message in recording.messages(copied):
            writer.write(message.topic, message.data, message.log_time_ns, message.publish_time_ns)
    return recording


def _readable_prefix(path: Path) -> tuple[int, bool]:
    """The end of the last complete record, and whether the file is complete (footer + magic).

    A closed file is recognised by its tail; otherwise the record headers are walked.

    Raises:
        McapError: the file does not start with the MCAP magic.
    """
    size = path.stat().st_size
    tail_size = _RECORD_PREFIX.size + _FOOTER_LENGTH + len(MAGIC)
    with path.open("rb") as stream:
        if stream.read(len(MAGIC)) != MAGIC:
            raise McapError(f"{path} is not an MCAP file (bad or missing magic)")
        if size >= len(MAGIC) + tail_size:
            stream.seek(size - tail_size)
            tail = stream.read(tail_size)
            if tail.endswith(MAGIC) and _RECORD_PREFIX.unpack_from(tail) == (
                Opcode.FOOTER,
                _FOOTER_LENGTH,
            ):
                return size, True
        offset = len(MAGIC)
        while offset + _RECORD_PREFIX.size <= size:
            stream.seek(offset)
            opcode, length = _RECORD_PREFIX.unpack(stream.read(_RECORD_PREFIX.size))
            end = offset + _RECORD_PREFIX.size + length
            if end > size or opcode == Opcode.FOOTER:  # a footer missing its closing magic
                break
            offset = end
    return offset, False


def _type_name(schema: Schema | None) -> str:
    return schema.name if schema is not None else ""


def _recorded(schema: Schema | None, channel: Channel, message: Message) -> RecordedMessage:
    return RecordedMessage(
        topic=channel.topic,
        type_name=_type_name(schema),
        data=message.data,
        log_time_ns=message.log_time,
        publish_time_ns=message.publish_time,
    )
