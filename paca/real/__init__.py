"""Step 2, thread B: the real scene, DDIM-inverted and reconstructed with capture."""

from paca.batching import inverse_scheduler
from paca.real.inversion import (
    RealResult,
    ddim_invert,
    encode_image,
    inversion_job,
    invert_real,
    psnr,
    real_program,
)

__all__ = ["RealResult", "ddim_invert", "encode_image", "inverse_scheduler", "inversion_job", "invert_real", "psnr",
           "real_program"]
