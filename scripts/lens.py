"""A camera lens's blur for the rig checks (`rig-check.py --optics`, `optics-check.py`)."""

import cv2
import numpy as np


def lens(img, sigma):
    """`img` (an equirectangular image) through a Gaussian blur of `sigma` pixels, wrapping at the seam."""
    if sigma <= 0:
        return img
    w, pad = img.shape[1], int(np.ceil(4 * sigma))
    wide = np.concatenate([img[:, w - pad:], img, img[:, :pad]], axis=1)
    return cv2.GaussianBlur(wide, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)[:, pad:pad + w]
