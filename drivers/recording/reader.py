"""Reads a run back into the project's types (Frame, Detections, RobotState, Goal, LawOutput, twists,
dicts), in the order they were written.

The file is read sequentially, chunk by chunk, so a recording cut short by a crash is readable up to
its last complete chunk. Without `salvage=True` any damage raises
InputError("<file>: truncated or corrupt recording: …"); with it, what was readable is returned and
`Recording.problem` says what was lost.
"""

from __future__ import annotations

import dataclasses
import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import lz4.frame
import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_protobuf.decoder import DecoderFactory

from vservo.drivers.interfaces import Frame
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording import codec
from vservo.drivers.recording.checks import MAX_SIDE_PX, MessageError, check_message
from vservo.drivers.recording.environment import METADATA_NAME
from vservo.drivers.recording.images import decode_image
from vservo.servo.errors import InputError, shown

_DECODERS = {
    ch.S_DETECTIONS: codec.detections_from_json,
    ch.S_GOAL: codec.goal_from_json,
    ch.S_ROBOT_STATE: codec.robot_state_from_json,
    ch.S_LAW: codec.law_from_json,
    ch.S_TWIST: codec.twist_from_json,
    ch.S_JSON: lambda d: d,
}
_MAGIC = b"\x89MCAP0\r\n"
_IMAGE_SCHEMAS = ("foxglove.CompressedImage", "foxglove.RawImage")


@dataclass
class Entry:
    topic: str
    t: float  # seconds (the log time written)
    value: Any


@dataclass
class Tick:
    """One control tick: a frame and the first message of each topic written after it."""

    frame: Frame
    values: dict[str, Any] = field(default_factory=dict)

    def get(self, topic: str, default: Any = None) -> Any:
        return self.values.get(topic, default)


@dataclass
class Recording:
    path: Path
    entries: list[Entry]
    metadata: dict[str, dict[str, str]]
    complete: bool  # the footer was reached
    problem: str | None = None  # what was lost, when not complete
    chunks: int = 0

    @property
    def image_encoding(self) -> str:
        return self.metadata.get("vservo", {}).get("image_encoding", "")

    @property
    def environment(self) -> dict[str, str] | None:
        """The numeric environment the run was computed in (drivers/recording/environment.py); None for
        recordings made before it was recorded."""
        return self.metadata.get(METADATA_NAME)

    def topics(self) -> list[str]:
        return sorted({e.topic for e in self.entries})

    def of(self, topic: str) -> list[Entry]:
        return [e for e in self.entries if e.topic == topic]

    def values(self, topic: str) -> list[Any]:
        return [e.value for e in self.entries if e.topic == topic]

    def first(self, topic: str) -> Any:
        return next((e.value for e in self.entries if e.topic == topic), None)

    @property
    def frames(self) -> list[Frame]:
        return self.values(ch.FRAME)

    def ticks(self, frame_topic: str = ch.FRAME) -> list[Tick]:
        ticks: list[Tick] = []
        for e in self.entries:
            if e.topic == frame_topic:
                ticks.append(Tick(e.value))
            elif ticks:
                ticks[-1].values.setdefault(e.topic, e.value)
        return ticks


class _ExactReads:
    """A file whose reads past its end raise EndOfFile: the mcap stream reader would accept short reads,
    and a chunk being written when the writer died declares a length of 2^64 - 1."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self._size = os.fstat(f.fileno()).st_size

    def read(self, n: int = -1) -> bytes:
        if n > self._size - self._f.tell():
            raise EndOfFile()
        return self._f.read(n)

    def tell(self) -> int:
        return self._f.tell()


class _BadMessageError(Exception):
    def __init__(self, topic: str, t: float, what: str) -> None:
        super().__init__(what)
        self.topic, self.t, self.what = topic, t, what


def _what(exc: BaseException) -> str:
    if isinstance(exc, KeyError):
        return f"field {exc.args[0]!r} is missing"
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text if len(text) <= 120 else text[:117] + "..."


class _Assembler:
    """Turns decoded MCAP messages into entries; a frame is complete when its meta message arrives.
    Every decoded value is checked (checks.py); a malformed one raises _BadMessageError."""

    def __init__(self) -> None:
        self.entries: list[Entry] = []
        self._pending: dict[str, Any] = {}  # image messages, not yet decoded
        self._proto = DecoderFactory()
        self._config_camera: dict | None = None  # the recorded config's camera section

    def _camera_size(self, camera: dict, name: str) -> tuple[int, int]:
        """(width, height) of a frame's recorded camera, which must be the recorded config's."""
        size = (camera["width"], camera["height"])
        if not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_SIDE_PX for v in size):
            raise MessageError(f"{name}: image size {shown(size[0])}x{shown(size[1])} is not one")
        for key, value in zip(("width", "height"), size, strict=True):
            expected = (self._config_camera or {}).get(key)
            if expected is not None and expected != value:
                raise MessageError(f"{name}.{key}: {value}, not the recorded config's camera.{key} "
                                   f"{shown(expected)}")
        return size

    def _image(self, topic: str, size: tuple[int, int]) -> np.ndarray | None:
        msg = self._pending.pop(topic, None)
        return None if msg is None else decode_image(msg, size)

    def add(self, topic: str, schema: Schema | None, encoding: str, log_time: int, data: bytes) -> None:
        n = len(self.entries)
        try:
            self._add(topic, schema, encoding, log_time, data)
            for entry in self.entries[n:]:
                check_message(entry.value)
        except (MessageError, KeyError, TypeError, ValueError, IndexError, AttributeError,
                OverflowError, DecodeError) as exc:
            raise _BadMessageError(topic, log_time * 1e-9, _what(exc)) from None

    def _add(self, topic: str, schema: Schema | None, encoding: str, log_time: int, data: bytes) -> None:
        name = schema.name if schema else ""
        t = log_time * 1e-9
        if name in _IMAGE_SCHEMAS:  # decoded when its frame's meta gives the camera's size
            self._pending[topic] = self._proto.decoder_for(encoding, schema)(data)
        elif name == ch.S_FRAME_META:
            base = topic.removesuffix(ch.META)
            meta = codec.loads(data)
            size = self._camera_size(meta["camera"], "camera")
            image = self._image(base, size)
            depth = self._image(base + ch.DEPTH, size) if meta["has_depth"] else None
            right = self._image(base + ch.RIGHT, self._camera_size(meta["right"]["camera"], "right.camera")
                                ) if "right" in meta else None
            if image is not None:
                self.entries.append(Entry(base, t, codec.frame_from_meta(meta, image, depth, right)))
        elif name in _DECODERS:
            value = _DECODERS[name](codec.loads(data))
            if topic == ch.CONFIG and self._config_camera is None and isinstance(value, dict):
                self._config_camera = value.get("camera") if isinstance(value.get("camera"), dict) else {}
            self.entries.append(Entry(topic, t, value))
        # Foxglove views (annotations, calibration, transforms) are derived data: skipped


MAX_CHUNK_BYTES = 256 * 2**20  # a chunk holds ~1 MB of messages, or one large raw frame


def _records(path: Path) -> Iterator[object]:
    with path.open("rb") as f:
        # no size limit here: _ExactReads refuses every read past the end of the file (a record cut short
        # declares 2^64 - 1 bytes: that is truncation, not damage); chunks are bounded by _decompressed
        reader = StreamReader(_ExactReads(f), validate_crcs=True, emit_chunks=True, record_size_limit=None)
        yield from reader.records


def _decompressed(chunk: Chunk) -> Chunk:
    """The chunk with its records decompressed, reading at most its declared size (itself at most
    MAX_CHUNK_BYTES): the mcap library trusts the size a zstd or lz4 frame declares, so a 17 KB file
    could make it allocate gigabytes."""
    size = chunk.uncompressed_size
    if size > MAX_CHUNK_BYTES:
        raise ValueError(f"a chunk declares {size} bytes uncompressed (at most {MAX_CHUNK_BYTES} are read)")
    try:
        if chunk.compression == "zstd":
            data = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)).read(size + 1)
        elif chunk.compression == "lz4":
            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size + 1)
        elif chunk.compression == "":
            data = chunk.data
        else:
            raise ValueError(f"unknown chunk compression {chunk.compression!r}")
    except (zstandard.ZstdError, RuntimeError) as exc:
        raise ValueError(f"a chunk does not decompress ({exc})") from None
    if len(data) != size:
        raise ValueError(f"a chunk decompresses to {'more' if len(data) > size else len(data)} bytes, "
                         f"not the {size} it declares")
    return dataclasses.replace(chunk, compression="", data=data)


def read_recording(path: str | Path, *, salvage: bool = False) -> Recording:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such recording")

    def bad(what: str) -> InputError:
        return InputError(f"{path}: truncated or corrupt recording: {what}")

    if path.stat().st_size == 0:
        raise bad("empty file")
    with path.open("rb") as f:
        if f.read(len(_MAGIC)) != _MAGIC:
            raise bad("not an MCAP file")
    schemas: dict[int, Schema] = {}
    chans: dict[int, Channel] = {}
    metadata: dict[str, dict[str, str]] = {}
    asm = _Assembler()
    chunks, complete, problem = 0, False, None

    def handle(record: object) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            chans[record.id] = record
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Message):
            c = chans[record.channel_id]
            asm.add(c.topic, schemas.get(c.schema_id), c.message_encoding, record.log_time, record.data)

    kept = 0
    try:
        for record in _records(path):
            if isinstance(record, Chunk):
                for r in breakup_chunk(_decompressed(record), validate_crc=True):
                    handle(r)
                chunks += 1
                kept = len(asm.entries)
            elif isinstance(record, Footer):
                complete = True
            else:
                handle(record)
    except _BadMessageError as exc:
        raise InputError(f"{path}: malformed message on {exc.topic} at t = {exc.t:.6f} s: "
                         f"{exc.what}") from None
    except EndOfFile:
        problem = f"ends without a footer after {chunks} complete chunks"
    except (McapError, ValueError, KeyError, struct.error, zlib.error, RuntimeError, UnicodeError) as exc:
        what = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        problem = f"damaged after {chunks} complete chunks ({what})"
    del asm.entries[kept if problem else len(asm.entries):]  # a chunk counts whole or not at all
    if problem and not (salvage and asm.entries):
        hint = f"; {len(asm.entries)} messages before it are readable with --salvage" if asm.entries else ""
        raise bad(problem + hint)
    version = metadata.get("vservo", {}).get("recording_version", ch.RECORDING_VERSION)
    if version != ch.RECORDING_VERSION:
        raise InputError(f"{path}: recording format {version}; this vservo reads format "
                         f"{ch.RECORDING_VERSION}")
    return Recording(path, asm.entries, metadata, complete, problem, chunks)


def twist_array(value: np.ndarray | None) -> np.ndarray:
    """A recorded twist, with "stop" (None) as zeros."""
    return np.zeros(6) if value is None else np.asarray(value, dtype=float)
