"""The project dialect: one generated module, reproducible from its XML, with ids no other dialect uses."""

from __future__ import annotations

import glob
import re
from pathlib import Path

import pymavlink

from uwbproto.dialect import regenerate
from uwbproto.dialect import uwb as d


def test_generated_dialect_is_reproducible_from_the_xml(tmp_path):
    fresh = regenerate.generate(tmp_path)
    assert fresh.read_text() == (Path(regenerate.HERE) / "uwb.py").read_text()


def test_dialect_ids_are_not_used_by_any_dialect_shipped_with_pymavlink():
    ours = {int(i) for i in re.findall(r'<message id="(\d+)"', (Path(regenerate.HERE) / "uwb.xml").read_text())}
    ours -= {291}  # ESC_STATUS restated from upstream common.xml
    used = set()
    for f in glob.glob(str(Path(pymavlink.__file__).parent / "dialects" / "v20" / "*.xml")):
        used |= {int(i) for i in re.findall(r'<message id="(\d+)"', Path(f).read_text())}
    assert ours == {52800, 52801} and not ours & used


def test_the_project_messages_are_there_with_their_ids_and_crc_extras():
    assert d.MAVLink_uwb_range_message.id == 52800
    assert d.MAVLink_motor_thrust_setpoint_message.id == 52801
    assert d.MAVLink_esc_status_message.id == 291 and d.MAVLink_esc_status_message.crc_extra == 10
    assert len(d.mavlink_map) > 200
