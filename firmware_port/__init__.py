"""C99 port of the estimator for an STM32F4-class flight controller, and its Python loader.

* `firmware_port.backend` — ctypes wrappers of the C core functions (the reference's signatures) and
  `CEkf`, the C estimator with the runtime interface of `companion.estimation.Ekf` (``--estimator c``).
* `firmware_port.budget` — the flash/RAM/stack/instruction budget check (``python -m firmware_port.budget``).
* `firmware_port.codegen` — generates the C constants from `companion.estimation.params`.
* `firmware_port.parity` — lockstep replay of a flight log through both estimators.

The C sources are in ``include/`` (the one public header ``ekf.h``) and ``src/``; see ``README.md``.
"""
