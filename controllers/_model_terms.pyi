"""Type stub of the extension compiled from ``_model_terms.cpp`` (see ``controllers/model_terms.py``)."""

import numpy as np

PINOCCHIO_VERSION: str

class ModelTerms:
    """The Pinocchio terms of a tick, written into the output arrays given at construction."""

    def __init__(self, model: str, feet: tuple[int, int], hand: int, out: dict[str, np.ndarray]) -> None: ...
    def set_hand(self, hand: int) -> None:
        """The hand frame of the next ticks."""
    def compute(self, q: np.ndarray, v: np.ndarray) -> None:
        """The terms at ``(q, v)``, into the output arrays."""
