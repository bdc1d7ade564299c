"""Compiled argument structures: the many arrays of a kernel handed over as one numba object.

A numba call unboxes every argument (about 85 ns an array); a StructRef holding them is
unboxed once. The expert's sample (``control.hosted.ExpertArgs``) and the env's step state
(``envs.fused.StepState``: a few subsystem structures, each described by a :class:`Layout`)
are built on :class:`FieldStructRef`.
Parameters a kernel only reads are stored as :func:`read_only_view`, so writable and frozen
source arrays give one numba type (one compiled signature).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref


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


class StateProxy(structref.StructRefProxy):
    """Base of the Python side of a state structure built by :meth:`Layout.pack`.

    From Python, a field reads as the array (or scalar) it was packed from (``fields``); the
    compiled kernels read the structure's own copy of the references.
    """

    def __getattr__(self, name):
        fields = self.__dict__.get("fields")
        if fields is None or name not in fields:
            raise AttributeError(f"{type(self).__name__} has no field {name!r}")
        return fields[name]


class Layout:
    """The fields of one state structure and how to pack, chunk and replace them.

    Args:
        fields: ``{name: shape}`` in the structure's order; ``shape`` documents the field
            (``"(B, N, 13)"``, ``"(3,)"``, ``"scalar"``); a field whose shape starts with
            ``(B,`` leads with the swarm axis and is cut by :meth:`chunk`.
        read_only: Names the kernels only read; packed as :func:`read_only_view` whatever the
            source array's flag, so writable and frozen sources give one compiled signature.
        pack: A compiled function ``pack(tuple_of_values) -> structure`` (``cache=True``).
    """

    def __init__(self, fields: dict[str, str], read_only=(), pack=None):
        self.fields = dict(fields)
        self.names = tuple(self.fields)
        self.read_only = frozenset(read_only)
        self.per_swarm = frozenset(k for k, s in self.fields.items() if s.startswith("(B,"))
        unknown = self.read_only - set(self.names)
        if unknown:
            raise ValueError(f"Layout: read-only names {sorted(unknown)} are not fields")
        self._pack = pack

    def pack(self, values: dict) -> StateProxy:
        """The structure of ``values`` (every field, no other name)."""
        if set(values) != set(self.names):
            raise ValueError(f"{self._pack.__name__}: missing {sorted(set(self.names) - set(values))}, "
                             f"unknown {sorted(set(values) - set(self.names))}")
        s = self._pack(tuple(read_only_view(values[k]) if k in self.read_only else values[k] for k in self.names))
        s.fields = {k: values[k] for k in self.names}
        return s

    def chunk(self, s: StateProxy, b0: int, b1: int) -> StateProxy:
        """``s`` with its per-swarm fields as the views ``[b0:b1]`` (the kernels' updates land
        in the full arrays); a per-swarm field of leading length 0 (a part that is off) stays
        empty."""
        return self.pack({k: v[b0:b1] if k in self.per_swarm else v for k, v in s.fields.items()})

    def check_swarms(self, s: StateProxy, num_swarms: int) -> None:
        """ValueError unless every per-swarm field of ``s`` has leading length ``num_swarms`` or 0."""
        for k in self.per_swarm:
            if s.fields[k].shape[0] not in (0, num_swarms):
                raise ValueError(f"{type(s).__name__}.{k} has leading length {s.fields[k].shape[0]}, not "
                                 f"B = {num_swarms} or 0")

    def replace(self, s: StateProxy, **changes) -> StateProxy:
        """A new structure of ``s``'s fields with ``changes`` (the arrays are shared)."""
        return self.pack({**s.fields, **changes})
