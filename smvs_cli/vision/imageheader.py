"""The pixel size of an image file from its header, read before the image is decoded.

A small file can declare a huge image (a 389 KB PNG of 20000 x 20000 px decodes to 400 MB and
more): the size is checked against the camera before OpenCV decodes anything. Formats read:
PNG (IHDR), JPEG (the first SOFn segment), BMP, PNM (P1..P6), WebP (VP8, VP8L, VP8X), TIFF
(the first IFD's ImageWidth / ImageLength). Anything else returns None (left to the decoder).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

__all__ = ["image_size"]

_HEAD = 1 << 16  # bytes read: enough for every header above but a JPEG with large metadata


def image_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) px from the header of ``path``, or None if the format is not one of
    the above or the header is not readable (the decoder then reports the file)."""
    with open(path, "rb") as f:
        head = f.read(_HEAD)
        try:
            if head.startswith(b"\x89PNG\r\n\x1a\n"):
                return _png(head)
            if head.startswith(b"\xff\xd8"):
                return _jpeg(f)
            if head.startswith(b"BM"):
                return _bmp(head)
            if head[:1] == b"P" and head[1:2] in b"123456" and len(head) > 2:
                return _pnm(head)
            if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
                return _webp(head)
            if head[:4] in (b"II*\x00", b"MM\x00*"):
                return _tiff(f, head)
        except (struct.error, ValueError, IndexError):
            return None
    return None


def _png(head: bytes) -> tuple[int, int] | None:
    if head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    return w, h


def _jpeg(f: BinaryIO) -> tuple[int, int] | None:
    f.seek(2)
    sof = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
    for _ in range(10000):  # segments before the frame header
        b = f.read(1)
        while b == b"\xff":
            b = f.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            continue  # no length
        if marker in (0xD9, 0xDA):
            return None  # end of image or start of scan before any frame header
        (length,) = struct.unpack(">H", f.read(2))
        if marker in sof:
            seg = f.read(5)
            h, w = struct.unpack(">HH", seg[1:5])
            return w, h
        f.seek(length - 2, 1)
    return None


def _bmp(head: bytes) -> tuple[int, int] | None:
    (size,) = struct.unpack("<I", head[14:18])
    if size == 12:  # OS/2 BITMAPCOREHEADER
        w, h = struct.unpack("<HH", head[18:22])
        return w, h
    w, h = struct.unpack("<ii", head[18:26])
    return abs(w), abs(h)


def _pnm(head: bytes) -> tuple[int, int] | None:
    tokens: list[int] = []
    text = head[2:].split(b"\n")
    for line in text:
        for tok in line.split(b"#", 1)[0].split():
            tokens.append(int(tok))
            if len(tokens) == 2:
                return tokens[0], tokens[1]
    return None


def _webp(head: bytes) -> tuple[int, int] | None:
    kind = head[12:16]
    if kind == b"VP8 ":
        w, h = struct.unpack("<HH", head[26:30])
        return w & 0x3FFF, h & 0x3FFF
    if kind == b"VP8L":
        b = head[21:25]
        bits = int.from_bytes(b, "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if kind == b"VP8X":
        w = int.from_bytes(head[24:27], "little") + 1
        h = int.from_bytes(head[27:30], "little") + 1
        return w, h
    return None


def _tiff(f: BinaryIO, head: bytes) -> tuple[int, int] | None:
    e = "<" if head[:2] == b"II" else ">"
    (ifd,) = struct.unpack(e + "I", head[4:8])
    f.seek(ifd)
    (n,) = struct.unpack(e + "H", f.read(2))
    w = h = None
    for _ in range(min(n, 4096)):
        tag, typ, _count, value = struct.unpack(e + "HHI4s", f.read(12))
        v = struct.unpack(e + ("H" if typ == 3 else "I"), value[: 2 if typ == 3 else 4])[0]
        if tag == 256:
            w = v
        elif tag == 257:
            h = v
    return (w, h) if w is not None and h is not None else None
