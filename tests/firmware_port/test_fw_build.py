"""Builds of the C port: strict float32-only C99 on the host and the Cortex-M4F, no double precision in the
host library, the size build (-Os, what the MCU runs) computing what the speed build computes, and the
loader's rebuild of a stale library."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from firmware_port import backend as C
from firmware_port import sources as S

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fw_helpers import ANCHORS, HOVER_W, TRUE_POS, config, start  # noqa: E402

STRICT = (
    *S.WARNINGS,
    "-Wconversion",
    "-Wshadow",
    "-Wcast-qual",
    "-Wstrict-prototypes",
    "-Wmissing-prototypes",
)


def _compile(cc: str, flags: tuple[str, ...], out: Path) -> None:
    mcu = (*S.CORE_SOURCES, *S.MP_SOURCES)
    for src in (*mcu, "host/ekf_host.c") if "arm" not in cc else mcu:
        res = subprocess.run(
            [
                cc,
                *flags,
                f"-I{S.ROOT / S.INCLUDE_DIR}",
                "-c",
                str(S.ROOT / src),
                "-o",
                str(out / (Path(src).stem + ".o")),
            ],
            capture_output=True,
            text=True,
        )
        assert res.returncode == 0, f"{src}:\n{res.stderr}"
        assert res.stderr == "", res.stderr


@pytest.mark.parametrize("opt", ["-O2", "-Os"])
def test_sources_compile_warning_free_as_strict_c99_on_the_host(tmp_path: Path, opt: str) -> None:
    _compile(shutil.which("cc") or "gcc", (*STRICT, *S.COMMON, opt), tmp_path)


def test_sources_compile_warning_free_for_the_cortex_m4f(tmp_path: Path) -> None:
    cc = shutil.which(S.ARM_CC)
    if cc is None:
        pytest.fail(
            "arm-none-eabi-gcc is missing: apt-get install -y --no-install-recommends gcc-arm-none-eabi "
            "(the budget check needs it too)"
        )
    flags = (*STRICT, *[f for f in S.ARM_FLAGS if not f.startswith("-W") and f != "-std=c99"])
    _compile(cc, flags, tmp_path)
    # and the example MCU glue (port/: static instance in CCM, DWT cycle counter) against the public header
    res = subprocess.run(
        [
            cc,
            *flags,
            f"-I{S.ROOT / S.INCLUDE_DIR}",
            "-c",
            str(S.ROOT / "port" / "ekf_port_cortex_m4.c"),
            "-o",
            str(tmp_path / "port.o"),
        ],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0 and res.stderr == "", res.stderr


def test_host_library_has_no_double_precision_instructions() -> None:
    objdump = shutil.which("objdump")
    assert objdump, "binutils objdump is needed"
    text = subprocess.run(
        [objdump, "-d", str(C.library_path())], capture_output=True, text=True, check=True
    ).stdout
    body = "\n".join(l for l in text.splitlines() if re.match(r"^\s+[0-9a-f]+:", l))
    double = re.findall(
        r"\b(v?(?:add|sub|mul|div|sqrt|min|max|ucomi|comi)sd|v?cvt\w*2sd|v?cvtsd2\w+|v?movsd\s+.*%xmm)", body
    )
    assert double == []
    assert len(re.findall(r"\bmulss\b", body)) > 500  # it is float32 code


def test_the_size_build_computes_what_the_speed_build_computes(tmp_path: Path) -> None:
    """-Os selects other code paths (one mirror instead of EKF_PU reads, the sequential-update loop): the
    MCU build is run here on the host against the tested speed build."""
    lib = tmp_path / "libekf_size.so"
    cc = shutil.which("cc") or "gcc"
    subprocess.run(
        [
            cc,
            "-shared",
            "-fPIC",
            *S.WARNINGS,
            *S.COMMON,
            "-Os",
            f"-I{S.ROOT / S.INCLUDE_DIR}",
            f'-DEKF_BUILD_HASH="{S.source_hash()}"',
            *[str(S.ROOT / s) for s in S.HOST_SOURCES],
            "-o",
            str(lib),
        ],
        check=True,
    )
    speed = C.CEkf(config())
    with C.library_override(lib):
        size = C.CEkf(config())
    rng = np.random.default_rng(5)
    rng_r = rng.normal(size=3000)
    t = start([speed, size], rng=rng)
    for est in (speed, size):
        est.push_esc(t, [HOVER_W * 1.02] * 4)
    xs, xz = [], []
    for k in range(3000):
        g, a = rng.normal(0, 0.05, 3), rng.normal(0, 3.0, 3) + [0, 0, 9.9]
        for est in (speed, size):
            if k % 5 == 0:
                a = (k // 5) % 5
                est.push_range(t - 300, a, float(np.linalg.norm(TRUE_POS - ANCHORS[a]) + 0.02 * rng_r[k]))
            est.push_imu(t, g, a)
        xs.append(speed.state.x)
        xz.append(size.state.x)
        t += 1000
    d = np.abs(np.array(xs) - np.array(xz))
    assert speed.phase.value == size.phase.value == "flight"
    Ps, Pz = speed.state.P, size.state.P
    sd = np.sqrt(np.diag(Ps))
    assert d.max() < 1e-5 and (np.abs(Ps - Pz) / np.outer(sd, sd)).max() < 1e-4


def test_the_loader_rebuilds_a_stale_library(tmp_path: Path) -> None:
    out = S.build_host_library(tmp_path / "lib.so")
    lib = C._open(out)  # noqa: SLF001
    assert lib.ekf_host_build_hash().decode() == S.source_hash()
    assert C.library().ekf_host_build_hash().decode() == S.source_hash()  # the loaded library is current


def test_setup_py_builds_exactly_the_host_sources() -> None:
    text = (S.ROOT.parent / "setup.py").read_text()
    assert "_src.HOST_SOURCES" in text and '"firmware_port._ekf_host"' in text and "_src.HOST_FLAGS" in text
