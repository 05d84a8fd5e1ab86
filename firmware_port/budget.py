"""Budget check of the C port: flash, static RAM, stack, instruction counts, no double precision.

``python -m firmware_port.budget`` builds

* the Cortex-M4F object (Debian ``gcc-arm-none-eabi``, `sources.ARM_FLAGS`: ``-mcpu=cortex-m4
  -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os -fstack-usage -fcallgraph-info=su``) and reads its section sizes
  (``arm-none-eabi-size -A``), its undefined symbols (``arm-none-eabi-nm -u``: any ``__aeabi_d*``/double
  helper, or anything but the compiler's own, fails) and the worst stack depth over the call graph
  (``.ci`` files: per-function frames from ``-fstack-usage`` summed along the deepest call chain);
* the host harness ``tests/budget_harness.c`` twice — the *proxy* build (``-O2 -fno-tree-vectorize -mavx
  -mfma -ffp-contract=fast``: scalar, 3-operand, one instruction per multiply-accumulate, like the
  Cortex-M4F's VFPv4 with ``vmla.f32``) and the *SSE2 baseline* (``-O2 -fno-tree-vectorize``) — and counts
  instructions per call under ``valgrind --tool=callgrind`` (deterministic).

It prints measured vs target vs the committed budget (``firmware_port/budget.json``, measured + 10 %), and
exits 1 if any target or budget is exceeded or a double-precision helper appears. ``--tighten`` rewrites
the budget file to min(current, measured + 10 %) — the budget only ever tightens. Exit 2: a tool is missing.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from . import sources as S

__all__ = [
    "TARGETS",
    "BUDGET_FILE",
    "Measurement",
    "BudgetReport",
    "measure",
    "check",
    "main",
    "ToolMissing",
    "PROXY_FLAGS",
    "SSE2_FLAGS",
    "CPI_ASSUMED",
    "CPI_PESSIMISTIC",
    "MCU_HZ",
]

BUDGET_FILE = S.ROOT / "budget.json"
HARNESS = S.ROOT / "tests" / "budget_harness.c"
MP_HARNESS = S.ROOT / "tests" / "mp_budget_harness.c"
FS_HARNESS = S.ROOT / "tests" / "fs_budget_harness.c"
RH_HARNESS = S.ROOT / "tests" / "fs_rh_budget_harness.c"
GLR_HARNESS = S.ROOT / "tests" / "fs_glr_budget_harness.c"

#: Targets per module (bytes, instructions per call); docs/firmware_port.md §3 derives them. The estimator
#: (unprefixed keys) has 24 KiB flash (16 KiB until the anchor-bias states, docs/firmware_port.md §3a), 2 KiB
#: static RAM, 1 KiB stack; the [P1] motion primitive (``mp_``) has its own 8 KiB flash, no static RAM,
#: 1 KiB stack and 12 000 instructions per primitive (generate + input test +
#: one plane test, the [P1] Sec. 8 mix). A module's stack is its own deepest chain: the two are called
#: from different tasks, never one inside the other. The [P4] failsafe core (``fs_``): 4 KiB flash, no static
#: RAM, 512 B stack, 1500 instructions per 800 Hz tick (propagate + supervisor step + emergency command:
#: 1.1 % of the 168 MHz Cortex-M4F at 1.5 cycles/instruction) and 4000 per 10 Hz delay-compensated update
#: over N = 21 steps (docs/firmware_port.md §3). The [P3] relaxed-hover controller (``rh_``, with its
#: committed 15-case failure table in flash): 8 KiB flash (the table is 3.5 KiB of it), no static RAM, 512 B
#: stack (the same rate-control task as the [P4] failsafe, which never runs at the same time), 2500
#: instructions per 500 Hz tick (0.75 % of the 168 MHz part at 1.5 cycles/instruction; docs/firmware_port.md §6c).
#: The GLR propeller-loss detector (``glr_``): 4 KiB flash, no static RAM (the caller owns the 6.8 KB state), 512
#: B stack (the IMU task), 8000 instructions per 1 kHz IMU sample — 4 hypotheses x 150 onsets, the GLR's
#: inherent cost: 7.1 % of the 168 MHz part at 1.5 cycles/instruction (docs/firmware_port.md §6d).
TARGETS: dict[str, int] = {
    "flash_bytes": 24 * 1024,  # restated from 16 KiB for the anchor-bias states: docs/firmware_port.md §3a
    "static_ram_bytes": 2 * 1024,
    "stack_bytes": 1024,
    "instr_predict_accel_B": 4000,
    "instr_predict_accel_A": 4000,
    "instr_range_B": 1500,
    "instr_range_A": 1500,
    "mp_flash_bytes": 8 * 1024,
    "mp_static_ram_bytes": 0,
    "mp_stack_bytes": 1024,
    "instr_mp_primitive": 12000,
    "fs_flash_bytes": 4 * 1024,
    "fs_static_ram_bytes": 0,
    "fs_stack_bytes": 512,
    "instr_fs_tick": 1500,
    "instr_fs_update": 4000,
    "rh_flash_bytes": 8 * 1024,
    "rh_static_ram_bytes": 0,
    "rh_stack_bytes": 512,
    "instr_rh_tick": 2500,
    "glr_flash_bytes": 4 * 1024,
    "glr_static_ram_bytes": 0,
    "glr_stack_bytes": 512,
    "instr_glr_sample": 8000,
}
PROXY_FLAGS = (*S.HOST_FLAGS, "-fno-tree-vectorize", "-mavx", "-mfma", "-ffp-contract=fast")
SSE2_FLAGS = (*S.HOST_FLAGS, "-fno-tree-vectorize")
#: Cycles per proxy instruction assumed for the CPU-load estimate on the 168 MHz Cortex-M4F (zero-wait
#: CCM data, ART-cached flash): most VFP ops 1 cycle, vldr/vstr 2 (pipelined pairs), vmla 3, divide and
#: sqrt 14; the pessimistic figure adds flash wait states and pipeline refills.
CPI_ASSUMED = 1.5
CPI_PESSIMISTIC = 2.5
MCU_HZ = 168e6
IMU_HZ = 1000.0
UWB_HZ = 200.0
#: Undefined symbols the object may reference (none today: sqrtf is one instruction, sin/cos are own).
ALLOWED_EXTERNAL = {"sqrtf", "sinf", "cosf"}
_DOUBLE_HELPER = re.compile(r"^(__aeabi_d\w+|__aeabi_[lu]?[fi]2d|__\w+df\d?|__extendsfdf2|__truncdfsf2)$")


class ToolMissing(RuntimeError):
    """A required tool (ARM toolchain, valgrind, compiler) is not installed."""


@dataclass
class Measurement:
    """Everything the check measured (bytes and instructions per call)."""

    values: dict[str, int] = field(default_factory=dict)
    sections: dict[str, int] = field(default_factory=dict)
    undefined: list[str] = field(default_factory=list)
    double_helpers: list[str] = field(default_factory=list)
    f64_instructions: int = 0
    stack_path: list[str] = field(default_factory=list)
    struct_sizes_arm: dict[str, int] = field(default_factory=dict)
    module_sections: dict[str, dict[str, int]] = field(default_factory=dict)
    module_stack_paths: dict[str, list[str]] = field(default_factory=dict)
    function_sizes: dict[str, int] = field(default_factory=dict)
    vfp_mnemonics: dict[str, int] = field(default_factory=dict)
    info: dict[str, float] = field(default_factory=dict)


@dataclass
class BudgetReport:
    measurement: Measurement
    budget: dict[str, int]
    failures: list[str]
    lines: list[str]

    @property
    def ok(self) -> bool:
        return not self.failures


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        hint = {
            "arm-none-eabi-gcc": "apt-get install -y --no-install-recommends gcc-arm-none-eabi",
            "valgrind": "apt-get install -y valgrind",
        }.get(name, "install it")
        raise ToolMissing(f"{name} not found ({hint})")
    return path


def _run(cmd: list[str], cwd: Path | None = None) -> str:
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"command failed ({res.returncode}): {' '.join(cmd)}\n{res.stdout}{res.stderr}")
    return res.stdout


# ------------------------------------------------------------------------------------------------------
# Cortex-M4F object
# ------------------------------------------------------------------------------------------------------
_PROBE = """#include "ekf.h"
const unsigned int ekf_probe_sizes[] = {sizeof(ekf_t), sizeof(ekf_core_t), sizeof(ekf_config_t),
                                        sizeof(ekf_health_t), sizeof(ekf_estimate_t)};
"""
_PROBE_NAMES = ("ekf_t", "ekf_core_t", "ekf_config_t", "ekf_health_t", "ekf_estimate_t")


def _stack_depth(ci_files: list[Path]) -> tuple[int, list[str]]:
    """Deepest call chain of the -fcallgraph-info=su graphs: (bytes, chain). Recursion or a dynamic frame
    fails."""
    frames: dict[str, int] = {}
    edges: dict[str, set[str]] = {}
    node_re = re.compile(r'node: \{ title: "([^"]+)" label: "[^"]*\\n(\d+) bytes \((\w+(?:,\w+)?)\)"')
    any_node = re.compile(r'node: \{ title: "([^"]+)"')
    edge_re = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
    for ci in ci_files:
        for line in ci.read_text().splitlines():
            m = node_re.search(line)
            if m:
                if m.group(3) != "static":
                    raise RuntimeError(f"{m.group(1)}: {m.group(3)} stack frame (no VLA/alloca allowed)")
                frames[m.group(1)] = int(m.group(2))
                continue
            m = any_node.search(line)
            if m:
                frames.setdefault(m.group(1), 0)  # external callee declared in this unit
                continue
            m = edge_re.search(line)
            if m:
                edges.setdefault(m.group(1), set()).add(m.group(2))
    memo: dict[str, tuple[int, list[str]]] = {}
    active: set[str] = set()

    def depth(fn: str) -> tuple[int, list[str]]:
        if fn in memo:
            return memo[fn]
        if fn in active:
            raise RuntimeError(f"recursion through {fn}")
        active.add(fn)
        best: tuple[int, list[str]] = (0, [])
        for callee in edges.get(fn, ()):
            d = depth(callee)
            if d[0] > best[0]:
                best = d
        active.discard(fn)
        memo[fn] = (frames.get(fn, 0) + best[0], [fn, *best[1]])
        return memo[fn]

    worst: tuple[int, list[str]] = (0, [])
    for fn in frames:
        d = depth(fn)
        if d[0] > worst[0]:
            worst = d
    return worst


def _module_name(prefix: str) -> str:
    return prefix.rstrip("_") or "ekf"


def measure_arm(m: Measurement, work: Path, modules: tuple[tuple[str, tuple[str, ...]], ...] = S.MODULES) -> None:
    cc = _tool(S.ARM_CC)
    size = _tool("arm-none-eabi-size")
    nm = _tool("arm-none-eabi-nm")
    objdump = _tool("arm-none-eabi-objdump")
    all_objs: list[Path] = []
    for prefix, module_sources in modules:
        mdir = work / _module_name(prefix)
        mdir.mkdir()
        objs: list[Path] = []
        for src in module_sources:
            obj = mdir / (Path(src).stem + ".o")
            _run(
                [cc, *S.ARM_FLAGS, f"-I{S.ROOT / S.INCLUDE_DIR}", "-c", str(S.ROOT / src), "-o", str(obj)],
                cwd=mdir,
            )
            objs.append(obj)
        all_objs += objs
        sections: dict[str, int] = {}
        for obj in objs:
            for line in _run([size, "-A", str(obj)]).splitlines():
                parts = line.split()
                if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
                    sections[parts[0]] = sections.get(parts[0], 0) + int(parts[1])
        kept = {k: v for k, v in sections.items() if v and not k.startswith((".comment", ".ARM.attr"))}
        m.module_sections[_module_name(prefix)] = kept
        if not prefix:
            m.sections = kept
        m.values[f"{prefix}flash_bytes"] = sum(
            v for k, v in sections.items() if k.startswith((".text", ".rodata", ".data"))
        )
        m.values[f"{prefix}static_ram_bytes"] = sum(v for k, v in sections.items() if k.startswith((".data", ".bss")))
        depth, chain = _stack_depth(sorted(mdir.glob("*.ci")))
        m.values[f"{prefix}stack_bytes"] = depth
        m.module_stack_paths[_module_name(prefix)] = chain
        if not prefix:
            m.stack_path = chain
    objs = all_objs
    defined: set[str] = set()
    undefined: set[str] = set()
    for obj in objs:
        for line in _run([nm, str(obj)]).splitlines():
            parts = line.split()
            if len(parts) == 2 and parts[0] == "U":
                undefined.add(parts[1])
            elif len(parts) == 3:
                defined.add(parts[2])
        for line in _run([nm, "-S", "--size-sort", "-t", "d", str(obj)]).splitlines():
            parts = line.split()
            if len(parts) == 4 and parts[2] in "tT":
                m.function_sizes[parts[3]] = int(parts[1])
    m.undefined = sorted(undefined - defined)
    m.double_helpers = [s for s in m.undefined if _DOUBLE_HELPER.match(s)]
    mnem: dict[str, int] = {}
    for obj in objs:
        for line in _run([objdump, "-d", str(obj)]).splitlines():
            parts = line.split("\t")
            if len(parts) >= 3 and parts[2].startswith("v"):
                op = parts[2].split()[0]
                mnem[op] = mnem.get(op, 0) + 1
    m.f64_instructions = sum(v for k, v in mnem.items() if k.endswith(".f64"))
    m.vfp_mnemonics = dict(sorted(mnem.items(), key=lambda kv: -kv[1])[:8])
    probe = work / "probe.c"
    probe.write_text(_PROBE)
    _run(
        [cc, *S.ARM_FLAGS, f"-I{S.ROOT / S.INCLUDE_DIR}", "-c", str(probe), "-o", str(work / "probe.o")],
        cwd=work,
    )
    dump = _run([objdump, "-s", "-j", ".rodata", str(work / "probe.o")])
    words: list[int] = []
    for line in dump.splitlines():
        mm = re.match(r"^\s*[0-9a-f]{4,}\s+((?:[0-9a-f]{8}\s){1,4})", line)
        if mm:
            words += [int.from_bytes(bytes.fromhex(w), "little") for w in mm.group(1).split()]
    m.struct_sizes_arm = dict(zip(_PROBE_NAMES, words, strict=False))


# ------------------------------------------------------------------------------------------------------
# host instruction counts
# ------------------------------------------------------------------------------------------------------
_BENCH = ("bench_predict_accel", "bench_range", "bench_tick")
N_CALLS = 500


_MP_BENCH = ("bench_mp_primitive",)
#: Primitives per callgrind run of the motion-primitive harness (a Sec. 8 sample: the mix of 1, 3, 5, ...
#: input-test sections and plane shortcuts converges to < 1 % at this size).
MP_N_CALLS = 5000


_FS_BENCH = ("bench_fs_tick", "bench_fs_update")
#: Ticks per callgrind run of the failsafe harness: 1600 of emergency hover and 800 of crash landing at
#: 800 Hz (a positioning loss), and one update per 80 ticks (10 Hz).
FS_N_CALLS = 2400
FS_UPDATE_EVERY = 80
FS_TICK_HZ = 800.0
FS_UPDATE_HZ = 10.0
_RH_BENCH = ("bench_rh_tick",)
#: Relaxed-hover ticks per callgrind run: 0.5 s of spin-up on the opposing pair, the hand-over, then the
#: minimum-power hover, at the runtime's 500 Hz.
RH_N_CALLS = 2400
RH_TICK_HZ = 500.0
_GLR_BENCH = ("bench_glr_sample",)
#: Detector samples per callgrind run: fault-free hover at the P6 IMU noise, 1 kHz; after the first 150 every
#: sample tests the full window.
GLR_N_CALLS = 3000
GLR_SAMPLE_HZ = 1000.0


def _build_harness(flags: tuple[str, ...], out: Path, sources: tuple[str, ...] = S.CORE_SOURCES,
                   harness: Path = HARNESS) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise ToolMissing("no host C compiler (cc)")
    _run(
        [
            cc,
            *flags,
            f"-I{S.ROOT / S.INCLUDE_DIR}",
            *[str(S.ROOT / s) for s in sources],
            str(harness),
            "-o",
            str(out),
        ]
    )
    return out


def _callgrind(exe: Path, mode: str, work: Path, bench: tuple[str, ...] = _BENCH, n_calls: int = N_CALLS
               ) -> dict[str, float]:
    valgrind = _tool("valgrind")
    annotate = _tool("callgrind_annotate")
    out = work / f"cg.{exe.name}.{mode}.out"
    _run(
        [
            valgrind,
            "--tool=callgrind",
            f"--callgrind-out-file={out}",
            *[f"--toggle-collect={b}" for b in bench],
            str(exe),
            "count",
            str(n_calls),
            *([mode] if mode else []),
        ]
    )
    text = _run([annotate, "--inclusive=yes", "--threshold=100", str(out)])
    counts: dict[str, float] = {}
    for line in text.splitlines():
        mm = re.match(r"^\s*([\d,]+)\s.*\b(bench_\w+)\b", line)
        if mm and mm.group(2) in bench:
            counts[mm.group(2)] = int(mm.group(1).replace(",", "")) / n_calls
    missing = [b for b in bench if b not in counts]
    if missing:
        raise RuntimeError(f"callgrind output lacks {missing}")
    return counts


def build_mp_harness(out: Path, flags: tuple[str, ...] = S.HOST_FLAGS) -> Path:
    """The motion-primitive harness (``count N`` / ``time N``), e.g. for the benchmark."""
    return _build_harness(flags, out, S.MP_SOURCES, MP_HARNESS)


def build_fs_harness(out: Path, flags: tuple[str, ...] = S.HOST_FLAGS) -> Path:
    """The failsafe harness (``count N`` / ``time N``), e.g. for the benchmark."""
    return _build_harness(flags, out, S.FS_SOURCES, FS_HARNESS)


def _cpu_load(m: Measurement, prefix: str, per: str, instructions: int, rate_hz: float) -> None:
    """``<prefix>_us_per_<per>``, ``<prefix>_cpu_load_pct`` and its pessimistic twin from an instruction count
    per call at ``rate_hz`` calls per second on the MCU."""
    m.info[f"{prefix}_us_per_{per}"] = instructions * CPI_ASSUMED / MCU_HZ * 1e6
    m.info[f"{prefix}_cpu_load_pct"] = 100.0 * instructions * rate_hz * CPI_ASSUMED / MCU_HZ
    m.info[f"{prefix}_cpu_load_pessimistic_pct"] = m.info[f"{prefix}_cpu_load_pct"] / CPI_ASSUMED * CPI_PESSIMISTIC


def build_rh_harness(out: Path, flags: tuple[str, ...] = S.HOST_FLAGS) -> Path:
    """The relaxed-hover harness (``count N`` / ``time N``)."""
    return _build_harness(flags, out, S.RH_SOURCES, RH_HARNESS)


def measure_rh_host(m: Measurement, work: Path) -> None:
    """Instructions per [P3] relaxed-hover tick on the proxy build, and its CPU load at 500 Hz."""
    res = _callgrind(build_rh_harness(work / "rh_harness_proxy", PROXY_FLAGS), "", work, _RH_BENCH, RH_N_CALLS)
    m.values["instr_rh_tick"] = math.ceil(res["bench_rh_tick"])
    _cpu_load(m, "rh", "tick", m.values["instr_rh_tick"], RH_TICK_HZ)


def measure_rh(work: Path) -> Measurement:
    """The relaxed-hover module's budget line alone (Cortex-M4F object + proxy instruction count)."""
    m = Measurement()
    measure_arm(m, work, tuple(mod for mod in S.MODULES if mod[0] == "rh_"))
    measure_rh_host(m, work)
    return m


def build_glr_harness(out: Path, flags: tuple[str, ...] = S.HOST_FLAGS) -> Path:
    """The GLR detector harness (``count N`` / ``time N``)."""
    return _build_harness(flags, out, S.GLR_SOURCES, GLR_HARNESS)


def measure_glr_host(m: Measurement, work: Path) -> None:
    """Instructions per GLR detector sample on the proxy build, and its CPU load at 1 kHz."""
    res = _callgrind(build_glr_harness(work / "glr_harness_proxy", PROXY_FLAGS), "", work, _GLR_BENCH, GLR_N_CALLS)
    m.values["instr_glr_sample"] = math.ceil(res["bench_glr_sample"])
    _cpu_load(m, "glr", "sample", m.values["instr_glr_sample"], GLR_SAMPLE_HZ)


def measure_glr(work: Path) -> Measurement:
    """The GLR detector module's budget line alone (Cortex-M4F object + proxy instruction count)."""
    m = Measurement()
    measure_arm(m, work, tuple(mod for mod in S.MODULES if mod[0] == "glr_"))
    measure_glr_host(m, work)
    return m


def measure_fs_host(m: Measurement, work: Path) -> None:
    """Instructions per failsafe tick and per delay-compensated update on the proxy build, and the CPU load."""
    fs_res = _callgrind(build_fs_harness(work / "fs_harness_proxy", PROXY_FLAGS), "", work, _FS_BENCH, FS_N_CALLS)
    # _callgrind divides by FS_N_CALLS; the update ran FS_N_CALLS // FS_UPDATE_EVERY times
    m.values["instr_fs_tick"] = math.ceil(fs_res["bench_fs_tick"])
    m.values["instr_fs_update"] = math.ceil(fs_res["bench_fs_update"] * FS_N_CALLS / (FS_N_CALLS // FS_UPDATE_EVERY))
    fs_cycles = (m.values["instr_fs_tick"] * FS_TICK_HZ + m.values["instr_fs_update"] * FS_UPDATE_HZ) * CPI_ASSUMED
    m.info["fs_cpu_load_pct"] = 100.0 * fs_cycles / MCU_HZ
    m.info["fs_cpu_load_pessimistic_pct"] = 100.0 * fs_cycles / CPI_ASSUMED * CPI_PESSIMISTIC / MCU_HZ
    m.info["fs_us_per_tick"] = m.values["instr_fs_tick"] * CPI_ASSUMED / MCU_HZ * 1e6


def measure_fs(work: Path) -> Measurement:
    """The failsafe module's budget line alone (Cortex-M4F object + proxy instruction counts)."""
    m = Measurement()
    measure_arm(m, work, tuple(mod for mod in S.MODULES if mod[0] == "fs_"))
    measure_fs_host(m, work)
    return m


def measure_host(m: Measurement, work: Path) -> None:
    proxy = _build_harness(PROXY_FLAGS, work / "harness_proxy")
    sse2 = _build_harness(SSE2_FLAGS, work / "harness_sse2")
    mp_proxy = build_mp_harness(work / "mp_harness_proxy", PROXY_FLAGS)
    mp_sse2 = build_mp_harness(work / "mp_harness_sse2", SSE2_FLAGS)
    jobs = {("proxy", "B"): (proxy, "B"), ("proxy", "A"): (proxy, "A"), ("sse2", "B"): (sse2, "B")}
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {k: pool.submit(_callgrind, exe, mode, work) for k, (exe, mode) in jobs.items()}
        mp_futures = {k: pool.submit(_callgrind, exe, "", work, _MP_BENCH, MP_N_CALLS)
                      for k, exe in (("proxy", mp_proxy), ("sse2", mp_sse2))}
        fs_future = pool.submit(measure_fs_host, m, work)
        rh_future = pool.submit(measure_rh_host, m, work)
        glr_future = pool.submit(measure_glr_host, m, work)
        res = {k: f.result() for k, f in futures.items()}
        mp_res = {k: f.result() for k, f in mp_futures.items()}
        fs_future.result()
        rh_future.result()
        glr_future.result()
    m.values["instr_mp_primitive"] = math.ceil(mp_res["proxy"]["bench_mp_primitive"])
    m.values["instr_sse2_mp_primitive"] = math.ceil(mp_res["sse2"]["bench_mp_primitive"])
    m.info["mp_us_per_primitive"] = m.values["instr_mp_primitive"] * CPI_ASSUMED / MCU_HZ * 1e6
    m.info["mp_us_per_primitive_pessimistic"] = m.values["instr_mp_primitive"] * CPI_PESSIMISTIC / MCU_HZ * 1e6
    for mode in ("B", "A"):
        c = res[("proxy", mode)]
        m.values[f"instr_predict_accel_{mode}"] = math.ceil(c["bench_predict_accel"])
        m.values[f"instr_range_{mode}"] = math.ceil(c["bench_range"])
        m.values[f"instr_tick_{mode}"] = math.ceil(c["bench_tick"])
    c = res[("sse2", "B")]
    m.values["instr_sse2_predict_accel_B"] = math.ceil(c["bench_predict_accel"])
    m.values["instr_sse2_range_B"] = math.ceil(c["bench_range"])
    m.values["instr_sse2_tick_B"] = math.ceil(c["bench_tick"])
    # CPU load at 1 kHz IMU + 200 Hz UWB on a 168 MHz Cortex-M4F: the runtime tick (ESC push, one range push
    # every 5th tick, predict + accelerometer + ranges due + supervision) at 1 kHz
    tick = m.values["instr_tick_B"]
    core = m.values["instr_predict_accel_B"] * IMU_HZ + m.values["instr_range_B"] * UWB_HZ
    m.info["cycles_per_s_core"] = core * CPI_ASSUMED
    m.info["cpu_load_core_pct"] = 100.0 * core * CPI_ASSUMED / MCU_HZ
    m.info["cpu_load_runtime_pct"] = 100.0 * tick * IMU_HZ * CPI_ASSUMED / MCU_HZ
    m.info["cpu_load_runtime_pessimistic_pct"] = 100.0 * tick * IMU_HZ * CPI_PESSIMISTIC / MCU_HZ
    m.info["us_per_tick"] = tick * CPI_ASSUMED / MCU_HZ * 1e6


def measure(*, host: bool = True, arm: bool = True) -> Measurement:
    m = Measurement()
    with tempfile.TemporaryDirectory(prefix="fw_budget_") as tmp:
        work = Path(tmp)
        if arm:
            measure_arm(m, work)
        if host:
            measure_host(m, work)
    return m


# ------------------------------------------------------------------------------------------------------
# verdict
# ------------------------------------------------------------------------------------------------------
def load_budget(path: Path = BUDGET_FILE) -> dict[str, int]:
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    return {k: int(v) for k, v in data.get("budget", {}).items()}


def check(m: Measurement, budget: dict[str, int]) -> BudgetReport:
    failures: list[str] = []
    lines = [f"{'metric':<28} {'measured':>9} {'target':>9} {'budget':>9}  status"]
    for key, val in m.values.items():
        target = TARGETS.get(key)
        limit = budget.get(key)
        status = "ok"
        if target is not None and val > target:
            status = "OVER TARGET"
            failures.append(f"{key}: {val} > target {target}")
        elif limit is not None and val > limit:
            status = "REGRESSION"
            failures.append(f"{key}: {val} > committed budget {limit} (measured + 10 %)")
        elif limit is None:
            status = "ok (no budget yet)"
        lines.append(
            f"{key:<28} {val:>9} {('' if target is None else target):>9} "
            f"{('' if limit is None else limit):>9}  {status}"
        )
    if m.double_helpers or m.f64_instructions:
        failures.append(
            f"double precision in the object: helpers {m.double_helpers}, "
            f"{m.f64_instructions} .f64 instructions"
        )
    libc = [s for s in m.undefined if s not in ALLOWED_EXTERNAL and not _DOUBLE_HELPER.match(s)]
    if libc:
        failures.append(f"undefined symbols outside the allowed set {sorted(ALLOWED_EXTERNAL)}: {libc}")
    lines.append(
        f"double-precision helpers: {m.double_helpers or 'none'}; .f64 instructions: "
        f"{m.f64_instructions}; undefined symbols: {m.undefined or 'none'}"
    )
    for name, secs in m.module_sections.items():
        lines.append(f"sections {name} (Cortex-M4F, -Os): " + ", ".join(f"{k} {v}" for k, v in secs.items()))
    if len(m.module_sections) > 1:
        total = sum(m.values.get(f"{p}flash_bytes", 0) for p, _ in S.MODULES)
        limit = sum(TARGETS.get(f"{p}flash_bytes", 0) for p, _ in S.MODULES)
        lines.append(f"flash of all modules: {total} B (sum of the per-module targets {limit} B)")
    if m.struct_sizes_arm:
        lines.append(
            "caller-owned structs (Cortex-M4F): "
            + ", ".join(f"{k} {v} B" for k, v in m.struct_sizes_arm.items())
        )
    for name, chain in m.module_stack_paths.items():
        lines.append(f"deepest call chain {name}: " + " → ".join(s.split(":")[-1] for s in chain))
    if m.stack_path and not m.module_stack_paths:
        lines.append("deepest call chain: " + " → ".join(s.split(":")[-1] for s in m.stack_path))
    if m.vfp_mnemonics:
        lines.append(
            "most frequent VFP instructions: " + ", ".join(f"{k} {v}" for k, v in m.vfp_mnemonics.items())
        )
    if "cpu_load_core_pct" in m.info:
        i = m.info
        lines.append(
            f"CPU load at {IMU_HZ:.0f} Hz IMU + {UWB_HZ:.0f} Hz UWB on a {MCU_HZ / 1e6:.0f} MHz Cortex-M4F, "
            f"{CPI_ASSUMED} cycles per proxy instruction: core {i['cpu_load_core_pct']:.2f} %, "
            f"whole runtime tick {i['cpu_load_runtime_pct']:.2f} % ({i['us_per_tick']:.1f} µs per tick); "
            f"at {CPI_PESSIMISTIC} cycles/instruction {i['cpu_load_runtime_pessimistic_pct']:.2f} %"
        )
    if "mp_us_per_primitive" in m.info:
        i = m.info
        lines.append(
            f"[P1] primitive (generate + input test + 1 plane, Sec. 8 mix) on a {MCU_HZ / 1e6:.0f} MHz "
            f"Cortex-M4F: {i['mp_us_per_primitive']:.1f} µs at {CPI_ASSUMED} cycles/instruction, "
            f"{i['mp_us_per_primitive_pessimistic']:.1f} µs at {CPI_PESSIMISTIC} (thesis STM32-F4: 149 µs, [P1] §8)"
        )
    if "fs_cpu_load_pct" in m.info:
        i = m.info
        lines.append(
            f"[P4] failsafe at {FS_TICK_HZ:.0f} Hz ticks + {FS_UPDATE_HZ:.0f} Hz updates on a {MCU_HZ / 1e6:.0f} MHz "
            f"Cortex-M4F: {i['fs_cpu_load_pct']:.2f} % CPU ({i['fs_us_per_tick']:.1f} µs per tick) at {CPI_ASSUMED} "
            f"cycles/instruction, {i['fs_cpu_load_pessimistic_pct']:.2f} % at {CPI_PESSIMISTIC}"
        )
    if "rh_cpu_load_pct" in m.info:
        i = m.info
        lines.append(
            f"[P3] relaxed hover at {RH_TICK_HZ:.0f} Hz on a {MCU_HZ / 1e6:.0f} MHz Cortex-M4F: "
            f"{i['rh_cpu_load_pct']:.2f} % CPU ({i['rh_us_per_tick']:.1f} µs per tick) at {CPI_ASSUMED} "
            f"cycles/instruction, {i['rh_cpu_load_pessimistic_pct']:.2f} % at {CPI_PESSIMISTIC}"
        )
    if "glr_cpu_load_pct" in m.info:
        i = m.info
        lines.append(
            f"GLR propeller-loss detector at {GLR_SAMPLE_HZ:.0f} Hz on a {MCU_HZ / 1e6:.0f} MHz Cortex-M4F: "
            f"{i['glr_cpu_load_pct']:.2f} % CPU ({i['glr_us_per_sample']:.1f} µs per sample) at {CPI_ASSUMED} "
            f"cycles/instruction, {i['glr_cpu_load_pessimistic_pct']:.2f} % at {CPI_PESSIMISTIC}"
        )
    return BudgetReport(m, budget, failures, lines)


def tightened(m: Measurement, budget: dict[str, int]) -> dict[str, int]:
    out = dict(budget)
    for key, val in m.values.items():
        new = math.ceil(val * 1.1)
        out[key] = min(out.get(key, new), new)
    return out


def write_budget(budget: dict[str, int], path: Path = BUDGET_FILE) -> None:
    data = {
        "comment": "committed budget of firmware_port (measured + 10 %, python -m firmware_port.budget "
        "--tighten); it only ever tightens. Targets: firmware_port/budget.py TARGETS.",
        "budget": dict(sorted(budget.items())),
    }
    path.write_text(json.dumps(data, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_port.budget", description=__doc__.split("\n")[0])
    ap.add_argument("--tighten", action="store_true", help="lower the committed budget to measured + 10 %%")
    ap.add_argument("--json", type=Path, help="also write the measurement as JSON")
    args = ap.parse_args(argv)
    try:
        m = measure()
    except ToolMissing as exc:
        print(f"budget check cannot run: {exc}", file=sys.stderr)
        return 2
    budget = load_budget()
    report = check(m, budget)
    print("\n".join(report.lines))
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "values": m.values,
                    "info": m.info,
                    "sections": m.sections,
                    "struct_sizes_arm": m.struct_sizes_arm,
                    "stack_path": m.stack_path,
                    "function_sizes": m.function_sizes,
                },
                indent=2,
            )
        )
    if args.tighten:
        write_budget(tightened(m, budget))
        print(f"budget written to {BUDGET_FILE}")
    if report.failures:
        print("FAILED:\n  " + "\n  ".join(report.failures))
        return 1
    print("budget check passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
