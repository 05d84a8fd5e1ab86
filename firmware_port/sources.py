"""Source lists, compiler flags and the source hash of the C port (stdlib only).

Used by the root ``setup.py`` (loaded by path: it runs before the package is importable), by
`firmware_port.backend` (to tell a stale host library and rebuild it) and by `firmware_port.budget`
(the Cortex-M4F object build and the callgrind host build). One list, so the three builds cannot drift.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent

#: The estimator itself: the MCU object build compiles exactly these.
CORE_SOURCES = (
    "src/ekf_core.c",
    "src/mm_accel.c",
    "src/mm_uwb.c",
    "src/supervisor.c",
    "src/init.c",
    "src/estimator.c",
    "src/ekf_defaults.c",
)
#: The [P1] motion primitive (generation, input and plane feasibility; companion/trajectory): its own
#: module with its own budget line (independent of the estimator: no shared symbols).
MP_SOURCES = (
    "src/mp_motion_primitive.c",
    "src/mp_polynomial.c",
    "src/mp_feasibility.c",
    "src/mp_batch.c",
)
#: The [P4] failsafe core (lateral estimator, emergency controller, supervisor switching logic;
#: companion/failsafe): its own module with its own budget line (own sin/cos: no shared symbols).
FS_SOURCES = (
    "src/fs_math.c",
    "src/fs_lateral_estimator.c",
    "src/fs_emergency_controller.c",
    "src/fs_supervisor.c",
    "src/fs_defaults.c",
)
#: The [P3] relaxed-hover controller and its committed failure table (companion/failsafe/relaxed_hover.py,
#: tables.py): its own budget line; it shares the failsafe's sin/cos (fs_math.c, counted in both lines).
RH_SOURCES = (
    "src/fs_math.c",
    "src/fs_relaxed_hover.c",
    "src/fs_relaxed_table.c",
)
#: The GLR propeller-loss detector (companion/failsafe/propeller_loss.py GlrPropellerLossDetector): its own
#: budget line (no sin/cos: no shared source).
GLR_SOURCES = (
    "src/fs_glr_detector.c",
    "src/fs_glr_defaults.c",
)
#: The MCU modules the budget measures one by one: (budget key prefix, sources). The estimator keeps the
#: unprefixed keys (flash_bytes, stack_bytes, ...) of the committed budget.
MODULES = (("", CORE_SOURCES), ("mp_", MP_SOURCES), ("fs_", FS_SOURCES), ("rh_", RH_SOURCES), ("glr_", GLR_SOURCES))
#: The host shared library adds the ctypes introspection glue.
HOST_SOURCES = CORE_SOURCES + MP_SOURCES + FS_SOURCES + RH_SOURCES[1:] + GLR_SOURCES + ("host/ekf_host.c",)
INCLUDE_DIR = "include"

#: The issue's warning set (float32 only: -Wdouble-promotion -Wfloat-conversion), as errors.
WARNINGS = (
    "-std=c99",
    "-pedantic",
    "-Wall",
    "-Wextra",
    "-Wdouble-promotion",
    "-Wfloat-conversion",
    "-Werror",
)
#: sqrtf as one instruction (no errno path); keep copy/zero loops as loops (no memcpy/memset calls).
COMMON = ("-fno-math-errno", "-fno-tree-loop-distribute-patterns")
#: Host shared library (the one Python loads).
HOST_FLAGS = WARNINGS + COMMON + ("-O2",)
#: Cortex-M4F object build (size and stack reports).
ARM_CC = "arm-none-eabi-gcc"
ARM_FLAGS = (
    WARNINGS
    + COMMON
    + (
        "-mcpu=cortex-m4",
        "-mthumb",
        "-mfpu=fpv4-sp-d16",
        "-mfloat-abi=hard",
        "-Os",
        "-ffreestanding",
        "-fstack-usage",
        "-fcallgraph-info=su",
    )
)


def hashed_files(root: Path = ROOT) -> list[Path]:
    """Every file whose content goes into the host library."""
    files = [*root.glob("include/*.h"), *root.glob("src/*.c"), *root.glob("src/*.h"), *root.glob("host/*.c")]
    return sorted(files, key=lambda p: p.relative_to(root).as_posix())


def source_hash(root: Path = ROOT) -> str:
    """SHA-256 (16 hex digits) of the relative paths and contents of `hashed_files`, and the flags."""
    h = hashlib.sha256()
    h.update(" ".join(HOST_FLAGS).encode())
    for p in hashed_files(root):
        h.update(p.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def build_host_library(out_path: Path, root: Path = ROOT, cc: str | None = None) -> Path:
    """Compile and link the host shared library in one compiler call (the loader's fallback)."""
    cc = cc or os.environ.get("CC", "cc")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_suffix(out_path.suffix + f".{os.getpid()}.tmp")
    cmd = [
        cc,
        "-shared",
        "-fPIC",
        *HOST_FLAGS,
        f"-I{root / INCLUDE_DIR}",
        f'-DEKF_BUILD_HASH="{source_hash(root)}"',
        *[str(root / s) for s in HOST_SOURCES],
        "-o",
        str(tmp),
    ]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    os.replace(tmp, out_path)
    return out_path
