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


def decode_image(msg: object) -> np.ndarray:
    """Pixels of a decoded foxglove.CompressedImage or foxglove.RawImage protobuf message."""
    if hasattr(msg, "format"):
        buf = np.frombuffer(msg.data, dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"undecodable {msg.format} image")
        return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    dtype, channels = {"mono8": (np.uint8, 1), "rgb8": (np.uint8, 3), "32FC1": (np.float32, 1)}[msg.encoding]
    flat = np.frombuffer(msg.data, dtype=dtype)
    shape = (msg.height, msg.width) if channels == 1 else (msg.height, msg.width, channels)
    return flat.reshape(shape).copy()
