"""Compiled hot loops: numba's ``njit`` with the project's cache policy.

Every compiled kernel of the core is declared with :func:`kernel` and *explicit type
signatures*, so numba compiles it (or loads it from its cache) when its module is
imported — at a node's or tool's start-up — and never later: a call with other argument
types raises ``TypeError`` instead of compiling on the first camera frame.

Cache location
--------------
numba caches next to the source (``__pycache__``). When the package directory is not
writable (an installed, colcon or system package) and ``NUMBA_CACHE_DIR`` is not set,
the cache goes to ``$XDG_CACHE_HOME/bodyfit_ros/numba`` (default ``~/.cache/...``);
:func:`cache_directory` says which applies. This module must be imported before numba
(every kernel module imports numba through it).
"""

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent


def user_cache_directory() -> Path:
    """The per-user cache used when the package directory is read-only."""
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'bodyfit_ros' / 'numba'


def _package_writable() -> bool:
    return os.access(PACKAGE_DIR, os.W_OK) and (
        not (PACKAGE_DIR / '__pycache__').exists()
        or os.access(PACKAGE_DIR / '__pycache__', os.W_OK))


def cache_directory() -> Path | None:
    """Where compiled kernels are cached: None = beside the sources (numba's default)."""
    configured = os.environ.get('NUMBA_CACHE_DIR')
    if configured:
        return Path(configured)
    return None if _package_writable() else user_cache_directory()


_chosen = cache_directory()
if _chosen is not None and not os.environ.get('NUMBA_CACHE_DIR'):
    os.environ['NUMBA_CACHE_DIR'] = str(_chosen)

import numba  # noqa: E402  (after NUMBA_CACHE_DIR is settled)


def kernel(signatures, **options):
    """``numba.njit`` with explicit signatures, cached, GIL released, numpy error model.

    Parameters
    ----------
    signatures : str or list of str
        numba type signatures, e.g. ``'void(f8[:, ::1], f8[::1])'``; the kernel is
        compiled for these alone (at import), so no call can trigger a compile later.
    **options
        Further ``numba.njit`` options (``fastmath`` stays off: results must match the
        numpy reference to rounding).
    """
    settings = dict(cache=True, nogil=True, error_model='numpy')
    settings.update(options)
    return numba.njit(signatures, **settings)
