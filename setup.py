"""Build hook: compiles the C port of the estimator (firmware_port/) into the host shared library that
`firmware_port.backend` loads with ctypes. Everything else about the package is in pyproject.toml.

The library is a plain C shared object (no Python C API) built as a setuptools Extension, so the normal
``pip install -e '.[test]'`` builds it with no manual step.
"""

import importlib.util
from pathlib import Path

from setuptools import Extension, setup

_HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location(
    "_firmware_port_sources", _HERE / "firmware_port" / "sources.py"
)
_src = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_src)

setup(
    ext_modules=[
        Extension(
            "firmware_port._ekf_host",
            sources=[f"firmware_port/{s}" for s in _src.HOST_SOURCES],
            include_dirs=[f"firmware_port/{_src.INCLUDE_DIR}"],
            extra_compile_args=[*_src.HOST_FLAGS, f'-DEKF_BUILD_HASH="{_src.source_hash()}"'],
        )
    ]
)
