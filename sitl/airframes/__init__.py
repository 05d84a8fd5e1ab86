"""Bundled airframe presets (TOML) and their loader.

Each file cites the thesis line of every number. ``load_airframe("p3")`` or ``load_airframe(path)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sitl.config import Section, read_toml
from sitl.physics.airframe import Airframe, AirframeError

__all__ = ["AIRFRAME_DIR", "list_airframes", "load_airframe", "parse_airframe"]

AIRFRAME_DIR = Path(__file__).resolve().parent


def _layout(section: Section, arm_m: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    layout = section.string("layout", "plus", choices=("plus", "x", "custom"))
    if layout == "custom":
        pos = section.matrix("rotor_positions_m", (n, 3), "m")
        spin = section.vector("rotor_spin", n, "")
        return pos, spin
    # Thesis numbering ([P3] §5.1): rotor 1 front, 2 left, 3 rear, 4 right, κ_fi = (−1)^i κ_f.
    angles = np.arange(n) * (2 * np.pi / n) + (np.pi / n if layout == "x" else 0.0)
    pos = np.stack([arm_m * np.cos(angles), arm_m * np.sin(angles), np.zeros(n)], axis=1)
    spin = np.array([(-1.0) ** (i + 1) for i in range(n)])
    return pos, spin


def parse_airframe(data: dict, source: str) -> Airframe:
    """Validate an airframe table (as read from TOML) into an :class:`Airframe`."""
    s = Section(data, source)
    name = s.string("name")
    description = s.string("description", "")
    n = s.integer("n_rotors", 4, ge=1, le=12)
    arm = s.number("arm_length_m", "m", gt=0)
    pos, spin = _layout(s, arm, n)
    if s.has("inertia_kg_m2"):
        inertia = s.matrix("inertia_kg_m2", (3, 3), "kg m^2")
    else:
        inertia = np.diag(s.vector("inertia_diag_kg_m2", 3, "kg m^2", ge=0))
    af = Airframe(
        name=name,
        description=description,
        mass_kg=s.number("mass_kg", "kg", gt=0),
        inertia_kg_m2=inertia,
        rotor_positions_m=pos,
        rotor_spin=spin,
        rotor_inertia_zz_kg_m2=s.number("rotor_inertia_zz_kg_m2", "kg m^2", ge=0),
        kappa_f_N_s2=s.number("kappa_f_N_s2", "N s^2/rad^2", gt=0),
        kappa_tau_N_m_s2=s.number("kappa_tau_N_m_s2", "N m s^2/rad^2", ge=0),
        rot_drag_N_m_s2=s.vector("rot_drag_N_m_s2", 3, "N m s^2/rad^2", ge=0),
        k_aero_N_s_m=s.vector("k_aero_N_s_m", 3, "N/((rad/s)(m/s))", [0.0, 0.0, 0.0]),
        tau_motor_s=s.number("tau_motor_s", "s", gt=0),
        thrust_min_N=s.number("thrust_min_N", "N", ge=0),
        thrust_max_N=s.number("thrust_max_N", "N", gt=0),
        esc_torque_constant_N_m_A=s.number("esc_torque_constant_N_m_A", "N m/A", 0.01, gt=0),
        esc_idle_current_A=s.number("esc_idle_current_A", "A", 0.3, ge=0),
        linear_drag_N_s_m=s.number("linear_drag_N_s_m", "N s/m", 0.0, ge=0),
    )
    s.finish()
    return af


def list_airframes() -> list[str]:
    """Names of the bundled presets."""
    return sorted(p.stem for p in AIRFRAME_DIR.glob("*.toml"))


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Load a bundled preset by name (``"p3"``, ``"p6"``) or an airframe TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        candidate = AIRFRAME_DIR / f"{name_or_path}.toml"
        if not candidate.exists():
            raise AirframeError(
                f"unknown airframe {str(name_or_path)!r}: expected one of {', '.join(list_airframes())} "
                "or a path to a .toml file"
            )
        path = candidate
    return parse_airframe(read_toml(path), str(path))
