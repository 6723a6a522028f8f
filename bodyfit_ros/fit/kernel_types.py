"""numba argument types of the fit's compiled kernels (:mod:`bodyfit_ros.compiled`).

Kernels read their inputs through the read-only array types (a writable array converts
to them; a read-only one, e.g. a per-state array the body keeps, could not be passed as a
writable type) and write their outputs through the writable ones. All are C-contiguous:
the Python functions that call a kernel make their arrays so, with
``np.ascontiguousarray(x, dtype=np.float64)`` (or ``np.int64``), which copies only when
needed.
"""

from bodyfit_ros.compiled import numba

_types = numba.types

#: Scalars.
F8 = _types.float64
I8 = _types.int64
B1 = _types.boolean
VOID = _types.void

#: Read-only C-contiguous inputs: float64 of 1, 2, 3 dimensions; int64 and bool of 1, 2.
IN_F1 = _types.Array(F8, 1, 'C', readonly=True)
IN_F2 = _types.Array(F8, 2, 'C', readonly=True)
IN_F3 = _types.Array(F8, 3, 'C', readonly=True)
IN_I1 = _types.Array(I8, 1, 'C', readonly=True)
IN_I2 = _types.Array(I8, 2, 'C', readonly=True)
IN_B1 = _types.Array(B1, 1, 'C', readonly=True)
IN_B2 = _types.Array(B1, 2, 'C', readonly=True)
IN_F32_2 = _types.Array(_types.float32, 2, 'C', readonly=True)

#: Writable C-contiguous outputs.
OUT_F1 = _types.Array(F8, 1, 'C')
OUT_F2 = _types.Array(F8, 2, 'C')
OUT_I1 = _types.Array(I8, 1, 'C')
OUT_I2 = _types.Array(I8, 2, 'C')
OUT_B1 = _types.Array(B1, 1, 'C')
