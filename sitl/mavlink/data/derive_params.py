"""Derive ``px4_v1_16_params.tsv`` from the PX4 v1.16.0 SIH parameter capture (both committed beside this file).

    python -m sitl.mavlink.data.derive_params [path/to/capture.tsv]

Input: ``px4_v1_16_sih_capture.tsv`` (name, type, value as PX4 sent them over MAVLink after a fresh boot; 916
rows plus ``_HASH_CHECK``; provenance in ``README.md`` here). Output columns:
``name type default min max values source``.

- Every parameter of the capture is kept, with its type and fresh-boot value as the default.
- Capture artefact: the 25 INT32 rows reading ``2143289344`` (0x7FC00000, the canonical float NaN) are PX4's
  ``-1`` defaults. An int32 -1 is sent bytewise as 0xFFFFFFFF, a NaN bit pattern, which the capture tool's
  float/JSON round trip collapsed to the canonical NaN; no INT32 in the capture is negative otherwise, and the
  PX4 metadata gives -1 for these (COM_FLTMODE1..6, COM_FLT_TIME_MAX, CAL_*_PRIO/ROT, MNT_MODE_IN,
  UXRCE_DDS_RX_TO). They are restored to -1.
- Ranges (``min``/``max``) and allowed values (``values``, enums and booleans) come from PX4's parameter
  metadata for the parameters listed in ``RANGES`` below (the ones the flight stack reads); the ``source``
  column names the metadata file. Parameters without an entry are accepted at any value of their type.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "px4_v1_16_params.tsv"
DEFAULT_IN = HERE / "px4_v1_16_sih_capture.tsv"
NAN_COLLAPSED_INT = 2143289344

CMD = "commander/commander_params.yaml"
TKO = "mc_pos_control/multicopter_takeoff_land_params.yaml"
LIM = "mc_pos_control/multicopter_position_control_limits_params.yaml"
AUT = "mc_pos_control/multicopter_autonomous_params.yaml"
RTL = "navigator/rtl_params.c"
GEO = "navigator/geofence_params.c"
MIS = "navigator/mission_params.c"
NAV = "navigator/navigator_params.c"
BOOL = "0,1"

# name: (min, max, values, source)   None = not given by the metadata
RANGES: dict[str, tuple[float | None, float | None, str | None, str]] = {
    "COM_DL_LOSS_T": (5, 300, None, CMD), "COM_HLDL_LOSS_T": (60, 3600, None, CMD),
    "COM_RC_LOSS_T": (0, 35, None, CMD), "COM_RC_IN_MODE": (0, 8, None, CMD),
    "COM_FAIL_ACT_T": (0, 25, None, CMD), "COM_OF_LOSS_T": (0, 60, None, CMD),
    "COM_ARM_IMU_ACC": (0.1, 1.0, None, CMD), "COM_ARM_IMU_GYR": (0.02, 0.3, None, CMD),
    "COM_ARM_MAG_ANG": (3, 180, None, CMD), "COM_RC_OVERRIDE": (0, 3, None, CMD),
    "COM_RC_STICK_OV": (5, 80, None, CMD), "COM_POS_FS_EPH": (-1, 400, None, CMD),
    "COM_VEL_FS_EVH": (0, None, None, CMD), "COM_FLIGHT_UUID": (0, None, None, CMD),
    "NAV_DLL_ACT": (0, 6, "0,1,2,3,5,6", CMD), "NAV_RCL_ACT": (1, 6, "1,2,3,5,6", CMD),
    "COM_RCL_EXCEPT": (0, 31, None, CMD), "COM_DLL_EXCEPT": (0, 31, None, CMD),
    "COM_ACT_FAIL_ACT": (0, 4, None, CMD), "COM_CPU_MAX": (-1, 100, None, CMD),
    "COM_RAM_MAX": (-1, 100, None, CMD), "COM_POWER_COUNT": (0, 4, None, CMD),
    "COM_LKDOWN_TKO": (-1, 5, None, CMD), "COM_SPOOLUP_TIME": (0, 30, None, CMD),
    "COM_WIND_WARN": (-1, None, None, CMD), "COM_FLT_TIME_MAX": (-1, None, None, CMD),
    "COM_WIND_MAX": (-1, None, None, CMD), "COM_POS_LOW_EPH": (-1, 1000, None, CMD),
    "COM_ARM_BAT_MIN": (-1, 0.9, None, CMD), "COM_THROW_SPEED": (0, None, None, CMD),
    "COM_LOW_BAT_ACT": (None, None, "0,2,3", CMD), "COM_OBL_RC_ACT": (None, None, "0,1,2,3,4,5,6,7", CMD),
    "COM_QC_ACT": (None, None, "-1,0,1,2", CMD), "COM_ARM_MAG_STR": (None, None, "0,1,2", CMD),
    "COM_ARM_WO_GPS": (None, None, "0,1,2", CMD), "COM_PREARM_MODE": (None, None, "0,1,2", CMD),
    "COM_ARM_ODID": (None, None, "0,1,2,3,4,5", CMD), "COM_WIND_MAX_ACT": (None, None, "0,1,2,3,4,5", CMD),
    "COM_POS_LOW_ACT": (None, None, "0,1,2,3,4,5", CMD), "COM_ARMABLE": (None, None, BOOL, CMD),
    "COM_FLTT_LOW_ACT": (None, None, "0,1,3", CMD), "COM_ARM_AUTH_MET": (None, None, BOOL, CMD),
    "COM_HOME_EN": (None, None, BOOL, CMD), "COM_HOME_IN_AIR": (None, None, BOOL, CMD),
    "COM_ARM_SWISBTN": (None, None, BOOL, CMD), "COM_DISARM_MAN": (None, None, BOOL, CMD),
    "COM_ARM_MIS_REQ": (None, None, BOOL, CMD), "COM_ARM_AUTH_REQ": (None, None, BOOL, CMD),
    "COM_PARACHUTE": (None, None, BOOL, CMD), "COM_ARM_CHK_ESCS": (None, None, BOOL, CMD),
    "COM_FORCE_SAFETY": (None, None, BOOL, CMD), "COM_ARM_HFLT_CHK": (None, None, BOOL, CMD),
    "COM_THROW_EN": (None, None, BOOL, CMD), "COM_MODE_ARM_CHK": (None, None, BOOL, CMD),
    "MPC_TKO_RAMP_T": (0, 5, None, TKO), "MPC_TKO_SPEED": (1, 5, None, TKO),
    "MPC_LAND_ALT1": (0, 122, None, TKO), "MPC_LAND_ALT2": (0, 122, None, TKO),
    "MPC_LAND_ALT3": (0, 122, None, TKO), "MPC_LAND_SPEED": (0.6, None, None, TKO),
    "MPC_LAND_CRWL": (0.1, None, None, TKO),
    "MPC_XY_VEL_MAX": (0, 20, None, LIM), "MPC_Z_VEL_MAX_UP": (0.5, 8, None, LIM),
    "MPC_Z_VEL_MAX_DN": (0.5, 4, None, LIM), "MPC_TILTMAX_AIR": (20, 89, None, LIM),
    "MPC_TILTMAX_LND": (5, 89, None, LIM), "MPC_THR_MIN": (0.05, 0.5, None, LIM),
    "MPC_THR_MAX": (0, 1, None, LIM), "MPC_ACC_DECOUPLE": (None, None, BOOL, LIM),
    "MPC_YAW_MODE": (0, 5, None, AUT), "MPC_YAWRAUTO_MAX": (5, 360, None, AUT),
    "MPC_YAWRAUTO_ACC": (5, 360, None, AUT), "MPC_XY_CRUISE": (3, 20, None, AUT),
    "MPC_Z_V_AUTO_UP": (0.5, 8, None, AUT), "MPC_Z_V_AUTO_DN": (0.5, 4, None, AUT),
    "MPC_ACC_HOR": (2, 15, None, AUT), "MPC_JERK_AUTO": (1, 80, None, AUT),
    "MPC_XY_TRAJ_P": (0.1, 1, None, AUT), "MPC_XY_ERR_MAX": (0.1, 10, None, AUT),
    "RTL_RETURN_ALT": (0, 150, None, RTL), "RTL_DESCEND_ALT": (2, 100, None, RTL),
    "RTL_LAND_DELAY": (-1, 300, None, RTL), "RTL_MIN_DIST": (0.5, 20, None, RTL),
    "GF_ACTION": (0, 5, None, GEO), "GF_SOURCE": (0, 1, None, GEO),
    "GF_MAX_HOR_DIST": (0, 10000, None, GEO), "GF_MAX_VER_DIST": (0, 10000, None, GEO),
    "GF_PREDICT": (None, None, BOOL, GEO),
    "MIS_TAKEOFF_ALT": (0, 80, None, MIS), "MIS_YAW_TMT": (-1, 20, None, MIS),
    "MIS_YAW_ERR": (0, 90, None, MIS),
    "NAV_LOITER_RAD": (25, 1000, None, NAV), "NAV_ACC_RAD": (0.05, 200, None, NAV),
}


def _fmt(v: float | None) -> str:
    return "" if v is None else repr(float(v))


def derive(src: Path) -> list[str]:
    rows = ["name\ttype\tdefault\tmin\tmax\tvalues\tsource"]
    for line in src.read_text().splitlines():
        if not line or line.startswith("#") or line.startswith("name\t"):
            continue
        name, ptype, value = line.split("\t")
        if name == "_HASH_CHECK":
            continue
        if ptype == "INT32":
            iv = int(value)
            default = "-1" if iv == NAN_COLLAPSED_INT else str(iv)
        else:
            default = repr(float(value))
        lo, hi, values, source = RANGES.get(name, (None, None, None, ""))
        rows.append("\t".join((name, ptype, default, _fmt(lo), _fmt(hi), values or "", source)))
    missing = set(RANGES) - {r.split("\t")[0] for r in rows[1:]}
    if missing:
        raise ValueError(f"RANGES names not in the capture: {sorted(missing)}")
    return rows


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    src = Path(args[0]) if args else DEFAULT_IN
    OUT.write_text("\n".join(derive(src)) + "\n")
    print(OUT)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
