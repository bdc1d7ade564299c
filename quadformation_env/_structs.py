"""Compiled argument structures: the many arrays of a kernel handed over as one numba object.

A numba call unboxes every argument (about 85 ns an array); a StructRef holding them is
unboxed once. The env's step (``envs.fused.StepArgs``) and the expert's sample
(``control.hosted.ExpertArgs``) are built on :class:`FieldStructRef`. Parameters a kernel only
reads are stored as :func:`read_only_view`, so writable and frozen source arrays give one
numba type (one compiled signature).
"""

from __future__ import annotations

import numba as nb
import numpy as np


class FieldStructRef(nb.types.StructRef):
    """A StructRef type whose fields keep the plain (non-literal) types of their values."""

    def preprocess_fields(self, fields):
        return tuple((name, nb.types.unliteral(typ)) for name, typ in fields)


def read_only_view(a):
    """``a`` as a read-only view (scalars unchanged)."""
    if not isinstance(a, np.ndarray):
        return a
    v = a.view()
    v.flags.writeable = False
    return v
