"""One BLAS/LAPACK thread for small dense work (threadpoolctl).

Small matrices (a few hundred rows) cost more in thread hand-offs than they gain on this project's 2-core machines
and oversubscribe a busy server: a GP marginal likelihood of 86 takes ran 9.7 ms an evaluation with two BLAS
threads and 0.9 ms with one.
"""

from __future__ import annotations

_BLAS = None


def one_blas_thread():
    """A context in which BLAS/LAPACK use one thread (the threadpoolctl controller is made once)."""
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController

        _BLAS = ThreadpoolController()
    return _BLAS.limit(limits=1, user_api="blas")
