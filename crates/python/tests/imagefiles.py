"""Readers for the files `dualbracket depth` writes, with the standard library and numpy only
(the tests install nothing else): uncompressed float32 TIFF (the tiff crate's baseline
strips) and 8/16-bit grey or RGB PNG."""

import struct
import zlib

import numpy as np


def read_tiff_f32(path):
    """A one-channel float32 TIFF (uncompressed strips, either byte order) as an H x W array."""
    data = open(path, "rb").read()
    order = {b"II": "<", b"MM": ">"}[data[:2]]
    (ifd,) = struct.unpack(order + "I", data[4:8])
    (count,) = struct.unpack(order + "H", data[ifd : ifd + 2])
    tags = {}
    for i in range(count):
        e = data[ifd + 2 + 12 * i : ifd + 14 + 12 * i]
        tag, typ, n = struct.unpack(order + "HHI", e[:8])
        size = {3: 2, 4: 4}.get(typ, 1)
        fmt = {3: "H", 4: "I"}.get(typ, "B")
        if n * size <= 4:
            raw = e[8 : 8 + n * size]
        else:
            (off,) = struct.unpack(order + "I", e[8:12])
            raw = data[off : off + n * size]
        tags[tag] = list(struct.unpack(order + fmt * n, raw))
    width, height = tags[256][0], tags[257][0]
    assert tags.get(259, [1])[0] == 1, "compressed TIFF"
    assert tags[258][0] == 32 and tags.get(339, [1])[0] == 3, "not float32"
    pixels = b"".join(data[o : o + n] for o, n in zip(tags[273], tags[279]))
    return np.frombuffer(pixels, dtype=order + "f4").reshape(height, width)


def _paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))


def read_png(path):
    """A non-interlaced 8- or 16-bit grey, RGB or RGBA PNG as an H x W (x C) array."""
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    pos, idat = 8, b""
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    assert interlace == 0
    channels = {0: 1, 2: 3, 4: 2, 6: 4}[colour]
    bpp = channels * depth // 8
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + w * bpp)
    out = np.zeros((h, w * bpp), dtype=np.int32)
    prev = np.zeros(w * bpp, dtype=np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        row = np.zeros(w * bpp, dtype=np.int32)
        if f in (0, 2):
            row = (line + (prev if f == 2 else 0)) & 255
        else:
            for x in range(w * bpp):
                a = row[x - bpp] if x >= bpp else 0
                b, c = prev[x], (prev[x - bpp] if x >= bpp else 0)
                pred = {1: a, 3: (a + b) // 2, 4: int(_paeth(np.int32(a), np.int32(b), np.int32(c)))}[f]
                row[x] = (line[x] + pred) & 255
        out[y], prev = row, row
    img = out.astype(np.uint8)
    if depth == 16:
        img = (img[:, 0::2].astype(np.uint16) << 8) | img[:, 1::2]
    img = img.reshape(h, w, channels)
    return img[:, :, 0] if channels == 1 else img
