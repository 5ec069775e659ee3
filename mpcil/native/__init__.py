"""Native code: the C build cache keyed by source, compiler and CPU (:mod:`~mpcil.native.cbuild`),
libraries built and loaded on first use (:mod:`~mpcil.native.lazy_library`), CasADi functions
compiled to C over a batch (:mod:`~mpcil.native.casadi_c`, :mod:`~mpcil.native.casadi_simd`), a
fork-safe thread pool, and the C sources of the shared kernels (``csrc/``).

May import: nothing of mpcil (the lowest layer).
"""
