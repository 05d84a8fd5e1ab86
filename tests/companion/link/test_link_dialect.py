"""The companion's copy of the project dialect cannot drift from the SITL's."""

from __future__ import annotations

import hashlib
from pathlib import Path

from companion.link.dialect import uwb as companion_dialect
from sitl.mavlink.dialect import uwb as sitl_dialect


def _definitions(mod):
    return {msgid: (cls.msgname, cls.crc_extra, cls.unpacker.format, tuple(cls.ordered_fieldnames),
                    tuple(cls.fieldnames), tuple(cls.array_lengths), tuple(cls.fieldtypes))
            for msgid, cls in mod.mavlink_map.items()}


def test_message_definitions_and_crcs_are_identical():
    ours, theirs = _definitions(companion_dialect), _definitions(sitl_dialect)
    assert ours.keys() == theirs.keys()
    assert [k for k in ours if ours[k] != theirs[k]] == []
    assert len(ours) > 200


def test_the_project_messages_are_there_with_their_ids_and_crc_extras():
    d = companion_dialect
    assert d.MAVLink_uwb_range_message.id == 52800
    assert d.MAVLink_motor_thrust_setpoint_message.id == 52801
    assert d.MAVLink_esc_status_message.id == 291 and d.MAVLink_esc_status_message.crc_extra == 10
    assert d.MAVLink_uwb_range_message.crc_extra == sitl_dialect.MAVLink_uwb_range_message.crc_extra


def test_the_module_is_a_byte_for_byte_copy():
    ours = Path(companion_dialect.__file__).read_bytes()
    theirs = Path(sitl_dialect.__file__).read_bytes()
    assert hashlib.sha256(ours).hexdigest() == hashlib.sha256(theirs).hexdigest(), (
        "refresh with: cp sitl/mavlink/dialect/uwb.py companion/link/dialect/uwb.py")
