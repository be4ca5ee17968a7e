"""TIFF reading for depth images (gg predict, Cornell's pcdXXXXd.tiff, Jacquard's *_perfect_depth.tiff).

tifffile reads uncompressed and deflate TIFFs itself; LZW (real Jacquard depth files), zstd,
JPEG and other codecs need the `imagecodecs` package, a base dependency of gg. Should it be
missing, a compressed file ends with a GGError that says how to install it, not tifffile's ValueError.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gg.types import GGError

INSTALL_IMAGECODECS = "pip install imagecodecs (a dependency of gg: reinstalling gg installs it too)"


def read_tiff(path: str | Path, what: str = "depth TIFF") -> np.ndarray:
    """The first image of a TIFF file, as stored (dtype and units unchanged).

    Args:
      path: .tif / .tiff file. what: names the file in error messages.

    Returns:
      the stored array, e.g. (H, W) float32 or uint16.

    Raises:
      GGError: missing file; a compression that needs `imagecodecs` when it is not installed
        (the message says how to install it); a corrupt or unreadable file.
    """
    import tifffile

    path = Path(path)
    try:
        return np.asarray(tifffile.imread(path))
    except FileNotFoundError:
        raise GGError(f"{what} not found: {path}") from None
    except Exception as e:  # tifffile raises several types for corrupt files
        msg = " ".join(str(e).split())
        if "imagecodecs" in msg:
            raise GGError(f"{path}: this {what} is compressed ({msg}); reading it needs the imagecodecs package: "
                          f"{INSTALL_IMAGECODECS}") from None
        raise GGError(f"cannot read {what} {path}: {type(e).__name__}: {msg[:200]}") from None
