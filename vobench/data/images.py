"""Checks of single image files and of a sequence's frames (what ``vobench run`` does before a
method sees a sequence, and ``vobench data check`` per image).

Kept apart from :mod:`vobench.data.check` (the whole-folder check, which reads the datasets with
:mod:`vobench.data.base`'s readers) so that :mod:`vobench.data.base` can validate frames without
the two importing each other. Both names are re-exported by :mod:`vobench.data.check`.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["check_image", "validate_sequence"]


def check_image(path, expected_hw=None, deep: bool = False) -> str | None:
    """One line describing what is wrong with image ``path``, or None when it looks fine.

    Cheap by default: the file exists, its header parses (Pillow), its size is ``expected_hw``
    (``(H, W)``, when given) and it ends with the format's end marker (JPEG ``FFD9``, PNG
    ``IEND`` chunk), which catches truncated files. ``deep``: also decode it fully with OpenCV.
    """
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        return f"{p}: image file not found"
    try:
        with Image.open(p) as im:
            fmt, (w, h) = im.format, im.size
    except (UnidentifiedImageError, OSError) as exc:
        return f"{p}: not a readable image ({exc.__class__.__name__})"
    if expected_hw is not None and (h, w) != tuple(int(v) for v in expected_hw):
        return f"{p}: image is {h}x{w}, the table says {expected_hw[0]}x{expected_hw[1]} (HxW)"
    with open(p, "rb") as fh:
        fh.seek(max(p.stat().st_size - 12, 0))
        tail = fh.read()
    if fmt == "JPEG" and not tail.rstrip(b"\0").endswith(b"\xff\xd9"):
        return f"{p}: truncated JPEG (no end-of-image marker)"
    if fmt == "PNG" and b"IEND" not in tail:
        return f"{p}: truncated PNG (no IEND chunk)"
    if deep:
        import cv2

        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            return f"{p}: OpenCV cannot decode the image"
        if img.shape[:2] != (h, w):
            return f"{p}: decodes to {img.shape[0]}x{img.shape[1]}, header says {h}x{w}"
    return None


def validate_sequence(sequence, cameras=None, deep: bool = False) -> list:
    """Every problem :func:`check_image` finds in the frames of ``sequence`` (its ``cameras``,
    default all): missing, unreadable, truncated files and frames whose size is not the stream's.

    The same checks as ``vobench data check``; ``vobench run`` calls it before a method sees the
    sequence, so corrupt input makes the sequence ``failed`` (naming the file), never ``complete``.
    """
    problems = []
    for channel in (cameras or list(sequence.cameras)):
        stream = sequence.camera(channel)
        for path in stream.image_paths:
            try:
                st = os.stat(path)
                key = (str(path), st.st_mtime_ns, st.st_size, tuple(stream.image_size or ()), deep)
            except OSError:
                key = None
            if key is not None and key in _PASSED:
                continue
            msg = check_image(path, stream.image_size, deep)
            if msg:
                problems.append(msg)
            elif key is not None:
                _PASSED.add(key)
    return problems


#: frames that passed :func:`validate_sequence` in this process, by (path, mtime, size, expected
#: size, deep): a pipeline that lists the same sequences in several stages checks each file once
_PASSED: set = set()
