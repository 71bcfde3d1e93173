"""One BLAS thread while the numerical kernels run, so their results do not depend on the thread count.

OpenBLAS and MKL split large products (along the summed dimension) and LAPACK factorisations
among their threads, so the partial sums, and with them the last bits of a ridge fit, depend on
how many threads the library happens to use. A long rollout amplifies those bits: the paper
preset's RESIDUAL rollouts parted from step 100 on between 1 and 2 BLAS threads. Fits, steps
and rollouts therefore run under :data:`single_threaded`, which makes their results
bit-identical whatever ``OMP_NUM_THREADS``/``OPENBLAS_NUM_THREADS`` or the machine's load.

The limit is process-wide (it is the libraries' own setting) and covers every BLAS threadpoolctl
finds (OpenBLAS, MKL, BLIS: numpy's and scipy's): it is taken when the first caller enters, in
any Python thread, and the previous limits come back when the last one leaves. Entering costs
some 10-30 us; nested calls cost a counter increment. OpenMP pools are left alone: none of the
kernels here uses one (a BLAS built on OpenMP is limited through its BLAS interface).
"""

from __future__ import annotations

import sys
import threading
from contextlib import ContextDecorator

from threadpoolctl import ThreadpoolController

__all__ = ["single_threaded"]


class _SingleThreaded(ContextDecorator):
    """Context manager and decorator; see the module docstring."""

    def __init__(self):
        self._lock = threading.Lock()
        self._depth = 0
        self._limiter = None
        self._controller = None
        self._n_modules = -1

    def _pools(self) -> ThreadpoolController:
        # Scanning the loaded libraries takes milliseconds, a cached scan microseconds; a native
        # library is loaded by an import, so the scan is renewed when the module count changes.
        if self._controller is None or len(sys.modules) != self._n_modules:
            self._controller, self._n_modules = ThreadpoolController(), len(sys.modules)
        return self._controller

    def __enter__(self):
        with self._lock:
            if self._depth == 0:
                self._limiter = self._pools().limit(limits=1, user_api="blas")
            self._depth += 1
        return self

    def __exit__(self, *exc):
        with self._lock:
            self._depth -= 1
            if self._depth == 0:
                self._limiter.restore_original_limits()
                self._limiter = None
        return False


#: ``with single_threaded:`` or ``@single_threaded`` -- one BLAS thread meanwhile.
single_threaded = _SingleThreaded()
