"""Camera images to Foxglove image messages and back. Frames are RGB (HxWx3) or mono (HxW) uint8;
depth is float32 metres. "raw" is lossless (replay of a raw recording is bit-identical), "jpeg" is
about 20x smaller but lossy."""

from __future__ import annotations

import cv2
import numpy as np
from foxglove.messages import CompressedImage, RawImage, Timestamp

from vservo.servo.errors import InputError

_RAW_ENCODINGS = {1: "mono8", 3: "rgb8"}


def timestamp(t: float) -> Timestamp:
    ns = max(0, round(t * 1e9))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def image_message(image: np.ndarray, t: float, encoding: str, frame_id: str,
                  jpeg_quality: int = 90) -> CompressedImage | RawImage:
    channels = 1 if image.ndim == 2 else image.shape[2]
    if image.dtype != np.uint8 or channels not in _RAW_ENCODINGS:
        raise InputError(f"recorder: cannot record a {image.dtype} image of shape {image.shape}")
    if encoding == "jpeg":
        bgr = image if channels == 1 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise InputError(f"recorder: JPEG encoding of a {image.shape} image failed")
        return CompressedImage(timestamp=timestamp(t), frame_id=frame_id, data=buf.tobytes(), format="jpeg")
    h, w = image.shape[:2]
    return RawImage(timestamp=timestamp(t), frame_id=frame_id, width=w, height=h,
                    encoding=_RAW_ENCODINGS[channels], step=w * channels,
                    data=np.ascontiguousarray(image).tobytes())


def depth_message(depth_m: np.ndarray, t: float, frame_id: str) -> RawImage:
    depth = np.ascontiguousarray(depth_m, dtype=np.float32)
    h, w = depth.shape
    return RawImage(timestamp=timestamp(t), frame_id=frame_id, width=w, height=h, encoding="32FC1",
                    step=4 * w, data=depth.tobytes())


_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}  # start of frame


def encoded_size(data: bytes) -> tuple[str, int, int]:
    """(format, width, height) of a PNG (its IHDR chunk) or a JPEG (its first start-of-frame segment),
    read from the header alone; ValueError for anything else."""
    if data[:8] == _PNG and data[12:16] == b"IHDR" and len(data) >= 24:
        return "PNG", int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] != b"\xff\xd8":
        raise ValueError("image: neither PNG nor JPEG")
    at = 2
    while at + 4 <= len(data):
        if data[at] != 0xFF:
            break
        marker = data[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # no length
            at += 2
            continue
        length = int.from_bytes(data[at + 2:at + 4], "big")
        if marker in _JPEG_SOF and length >= 7 and at + 9 <= len(data):
            height, width = (int.from_bytes(data[i:i + 2], "big") for i in (at + 5, at + 7))
            return "JPEG", width, height
        if marker in (0xD9, 0xDA) or length < 2:  # end of image, or the scan: no frame header before it
            break
        at += 2 + length
    raise ValueError("image: a JPEG without a frame header")


def decode_image(msg: object, size: tuple[int, int]) -> np.ndarray:
    """Pixels of a decoded foxglove.CompressedImage (PNG or JPEG) or foxglove.RawImage protobuf message
    whose header says it is `size` (width, height) pixels: another size is refused before decoding (a
    small file can hold a huge PNG or JPEG)."""
    if hasattr(msg, "format"):
        kind, w, h = encoded_size(msg.data)
    else:
        kind, w, h = "RawImage", int(msg.width), int(msg.height)
    if (w, h) != tuple(size):
        raise ValueError(f"image: {w}x{h} px ({kind} header), not the recorded camera's {size[0]}x{size[1]}: "
                         "not decoded")
    if hasattr(msg, "format"):
        img = cv2.imdecode(np.frombuffer(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None or img.shape[:2] != (h, w):
            raise ValueError(f"undecodable {msg.format} image")
        return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    dtype, channels = {"mono8": (np.uint8, 1), "rgb8": (np.uint8, 3), "32FC1": (np.float32, 1)}[msg.encoding]
    flat = np.frombuffer(msg.data, dtype=dtype)
    shape = (msg.height, msg.width) if channels == 1 else (msg.height, msg.width, channels)
    return flat.reshape(shape).copy()
