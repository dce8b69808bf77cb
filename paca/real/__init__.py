"""Step 2, thread B: the real scene, DDIM-inverted and reconstructed with capture."""

from paca.real.inversion import (
    RealResult,
    ddim_invert,
    encode_image,
    inverse_scheduler,
    invert_real,
    psnr,
)

__all__ = ["RealResult", "ddim_invert", "encode_image", "inverse_scheduler", "invert_real", "psnr"]
