"""Grey images read from files: PNG or TIFF (8 or 16 bit, 32-bit integer or float) and ``.npy``.

One reader for the images a user hands to ILP (a frame to compress or assess, its ROI or
richness weights). A pure domain module: a file in, an array out, every failure an
:class:`~ilp.errors.InputError` that names the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ilp.errors import InputError

__all__ = ["GREY_MODES", "read_grey"]

GREY_MODES = ("L", "I;16", "I;16B", "I", "F")
"""The PIL modes of a grey image: 8-bit, 16-bit (little and big endian), 32-bit integer, float."""


def read_grey(path: str | Path, what: str = "image", *, uint16: bool = False) -> NDArray[Any]:
    """A grey image as an array of shape (rows, cols), in the file's own sample type.

    A ``.npy`` file is loaded as it is (no pickles), any other file with PIL, which must give
    one of :data:`GREY_MODES` (a colour or palette image is refused, not converted).

    Parameters
    ----------
    path : str or Path
        PNG, TIFF or any grey image PIL reads, or a NumPy ``.npy`` file (any shape and type).
    what : str, optional
        What the file is, for the messages (``"image"``, ``"ROI"``): ``"{what} {path}: ..."``.
    uint16 : bool, optional
        Give an image PIL reads as 32-bit integers (a 16-bit PNG on some Pillow versions, an
        ``I`` TIFF) as uint16, its samples checked to lie in 0..65535: the codec's and the
        science's sample type. A ``.npy`` array is never converted.

    Returns
    -------
    ndarray
        uint8 (``L``), uint16 (``I;16``, ``I;16B`` or ``uint16``), int32 (``I``) or float32
        (``F``) for an image; the stored array for a ``.npy`` file.

    Raises
    ------
    InputError
        No such file, a ``.npy`` file NumPy cannot load without pickles, a file PIL cannot
        read, an image that is not grey, or (``uint16``) samples outside 0..65535.

    Examples
    --------
    >>> read_grey("frames/frame_00000.png", uint16=True)  # doctest: +SKIP
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} {path}: no such file")
    if path.suffix.lower() == ".npy":
        try:
            return np.load(path, allow_pickle=False)
        except ValueError as exc:
            raise InputError(f"{what} {path}: not a numpy array file: {exc}") from exc
    from PIL import Image, UnidentifiedImageError  # a .npy file needs no PIL

    try:
        with Image.open(path) as im:
            if im.mode not in GREY_MODES:
                raise InputError(f"{what} {path}: grey images only, got mode {im.mode}")
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(f"{what} {path}: cannot read the image: {exc}") from exc
    if uint16 and arr.dtype.kind == "i":
        if arr.min() < 0 or arr.max() > 65535:
            raise InputError(f"{what} {path}: samples outside 0..65535")
        arr = arr.astype(np.uint16)
    return arr
