"""One BLAS thread for the tracker's small per-frame solves.

The LM normal equations are tens of unknowns; several BLAS threads fighting over two
cores (and with the DDS threads) made a tracker step 5x slower (0.9 s vs 4.9 s per frame,
measured). Call :func:`use_one_blas_thread` before numpy is first imported — at the top
of an entry-point module; a setting already in the environment wins.
"""

import os

BLAS_THREAD_VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


def use_one_blas_thread() -> None:
    """Default every BLAS/OpenMP thread-count variable to 1 (unless already set)."""
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, '1')
