"""The joint representation R(w) = Step(M(w, T/2), tau1) + Step(M(w, 1), tau2).

The mid-denoising map gives the object's conceptual region, the last-step map its feature-rich
core. They are kept as two masks rather than one summed image so that matching can use each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from paca.errors import InputError
from paca.limits import TAU_CORE, TAU_REGION


@dataclass
class Representation:
    region: np.ndarray  # bool (H, W): Step(M(w, T/2), tau1)
    core: np.ndarray  # bool (H, W): Step(M(w, 1), tau2)
    mid: np.ndarray  # float32 (H, W) in [0, 1]: M(w, T/2)
    final: np.ndarray  # float32 (H, W) in [0, 1]: M(w, 1)

    @property
    def joint(self) -> np.ndarray:
        """R(w) as the paper writes it: 0, 1 or 2 per pixel."""
        return self.region.astype(np.uint8) + self.core.astype(np.uint8)


def check_threshold(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise InputError(name, f"must lie in [0, 1], got {value}")


def joint_representation(mid: np.ndarray, final: np.ndarray, tau_region: float = TAU_REGION,
                         tau_core: float = TAU_CORE) -> Representation:
    check_threshold("tau_region", tau_region)
    check_threshold("tau_core", tau_core)
    mid = np.asarray(mid, dtype=np.float32)
    final = np.asarray(final, dtype=np.float32)
    if mid.shape != final.shape:
        raise InputError("maps", f"mid {mid.shape} and final {final.shape} maps differ in shape")
    return Representation(region=mid >= tau_region, core=final >= tau_core, mid=mid, final=final)
