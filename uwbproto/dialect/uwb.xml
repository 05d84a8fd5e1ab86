<?xml version="1.0"?>
<!--
  Project dialect of the UWB companion stack (see docs/mavlink.md, "Dialect").

  It includes common.xml (a pinned copy of the one shipped with pymavlink 2.4.50, beside this file) and adds
  the two messages the project needs that neither common.xml nor PX4 v1.16 offers:

  - UWB_RANGE (52800): one two-way-ranging result of the vehicle's UWB tag, sent by the tag's own component.
  - MOTOR_THRUST_SETPOINT (52801): direct per-motor thrust setpoints from the companion (propeller-loss
    failsafe). PX4 v1.16 no longer acts on SET_ACTUATOR_CONTROL_TARGET (139): since the v1.14 control
    allocation it is parsed but publishes a topic nothing consumes (https://github.com/PX4/PX4-Autopilot/issues/21058); direct motor control in
    PX4 v1.16 is only available as uORB ActuatorMotors over the ROS 2 bridge. The message below carries the
    same information (one value per motor, NaN = motor off), in newtons.

  Message ids: 52800-52809 is reserved for this dialect. It lies in the unallocated gap above csAirLink
  (52000-52099; pymavlink's all.xml names 52100 as the next range to allocate) and below storm32 (60000-60049);
  no dialect shipped with pymavlink 2.4.50 uses an id between 52002 and 59999 (tests/uwbproto/test_dialect.py
  checks this). Clients that do not know the dialect drop these frames (unknown id, CRC extra unknown).

  Regenerate the Python module (committed beside this file) with:
    python -m uwbproto.dialect.regenerate
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="UWB_RANGE_FLAGS" bitmask="true">
      <description>Quality flags of a UWB_RANGE measurement, as the tag reports them.</description>
      <entry value="1" name="UWB_RANGE_FLAGS_INVALID">
        <description>The tag marks this exchange as failed (timeout, garbage); range_m must not be used.</description>
      </entry>
      <entry value="2" name="UWB_RANGE_FLAGS_NLOS_SUSPECTED">
        <description>The tag's first-path/receive power heuristic suspects a non-line-of-sight path.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <!-- ESC_STATUS is part of upstream common.xml (id 291) but missing from the common.xml pymavlink 2.4.50
         ships; it is restated here with upstream's exact name, field names, types and order, so its CRC_EXTRA
         equals upstream's and PX4/MAVSDK decode it. -->
    <message id="291" name="ESC_STATUS">
      <description>ESC information for higher rate streaming. Recommended streaming rate is ~10 Hz. Information that changes more slowly is sent in ESC_INFO. It should typically only be streamed on high-bandwidth links (i.e. to a companion computer).</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message. minValue = 0, maxValue = 60, increment = 4.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (UNIX Epoch time or time since system boot). The receiving end can infer timestamp format (since 1.1.1970 or since system boot) by checking for the magnitude of the number.</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Reported motor RPM from each ESC (negative for reverse rotation).</field>
      <field type="float[4]" name="voltage" units="V">Voltage measured from each ESC.</field>
      <field type="float[4]" name="current" units="A">Current measured from each ESC.</field>
    </message>
    <message id="52800" name="UWB_RANGE">
      <description>One two-way-ranging result between the vehicle's UWB tag and a fixed anchor. Sent by the tag's own component when the exchange completes (event driven, not a configured stream). Anchor positions are configuration, not telemetry.</description>
      <field type="uint64_t" name="time_usec" units="us">Time the range was produced (end of the exchange), in the sender's boot time.</field>
      <field type="float" name="range_m" units="m">Measured distance tag to anchor.</field>
      <field type="float" name="range_std_m" units="m" invalid="NaN">Standard deviation of range_m as estimated by the tag, NaN if unknown.</field>
      <field type="float" name="rssi_dbm" units="dBm" invalid="NaN">Receive signal strength, NaN if unknown.</field>
      <field type="uint16_t" name="anchor_id">Anchor index (into the scenario's anchor table).</field>
      <field type="uint16_t" name="seq">Per-tag counter of exchanges, wraps at 65535; gaps reveal lost measurements.</field>
      <field type="uint8_t" name="flags" enum="UWB_RANGE_FLAGS" display="bitmask">Quality flags.</field>
    </message>
    <message id="52801" name="MOTOR_THRUST_SETPOINT">
      <description>Direct per-motor thrust setpoints that bypass the vehicle's position, attitude and rate controllers (used by the propeller-loss failsafe at 250 Hz or more). Accepted as an offboard proof of life like the other offboard setpoints; the vehicle falls back to its offboard-loss action when the stream stops.</description>
      <field type="uint64_t" name="time_usec" units="us">Sender's timestamp.</field>
      <field type="float[8]" name="thrust_n" units="N" invalid="[NaN]">Thrust setpoint per motor in motor order, along the motor's thrust axis. NaN: motor off (not driven).</field>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint8_t" name="motor_count">Number of valid entries in thrust_n (the rest are ignored).</field>
    </message>
  </messages>
</mavlink>
