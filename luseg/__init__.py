"""LuSeg: RGB-D negative/positive obstacle segmentation for lunar rovers (Jiao et al., IROS 2025).

Classes everywhere: 0 background, 1 negative obstacle (crater), 2 positive obstacle (rock); 255 ignore.
"""

from luseg.errors import DatasetError, LusegError

__all__ = ["CLASS_COLORS", "CLASS_NAMES", "IGNORE_INDEX", "NUM_CLASSES", "DatasetError", "LusegError"]
__version__ = "0.1.0"

NUM_CLASSES = 3
IGNORE_INDEX = 255
CLASS_NAMES = ("background", "negative", "positive")
# The paper's display palette (RGB).
CLASS_COLORS = ((0, 0, 0), (0, 163, 226), (173, 69, 31))
