<?xml version="1.0"?>
<!-- The project's MAVLink dialect: what common.xml lacks for inclined-surface landing SITL. -->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>0</dialect>
  <enums>
    <enum name="MAV_CMD">
      <entry value="42700" name="MAV_CMD_NAV_INCLINE_LAND" hasLocation="true" isDestination="true">
        <description>Land on an inclined surface: fly to a gate above the touchdown point, then descend along the approach direction and hold the impact speed until the landing gear reports touchdown, then hand over to the controller's touchdown logic.</description>
        <param index="1" label="Speed" units="m/s" minValue="0">Impact speed along the approach direction.</param>
        <param index="2" label="Dir X">Approach direction, local NED, unit vector x (0 0 1 = straight down).</param>
        <param index="3" label="Dir Y">Approach direction, local NED, unit vector y.</param>
        <param index="4" label="Dir Z">Approach direction, local NED, unit vector z.</param>
        <param index="5" label="X" units="m">Touchdown point, local NED x.</param>
        <param index="6" label="Y" units="m">Touchdown point, local NED y.</param>
        <param index="7" label="Z" units="m">Touchdown point, local NED z.</param>
      </entry>
    </enum>
    <enum name="LANDING_GEAR_SWITCH_FLAGS" bitmask="true">
      <description>Landing-gear limit switches, one bit per leg.</description>
      <entry value="1" name="LANDING_GEAR_SWITCH_LEG1"><description>Leg 1 (+x) pressed.</description></entry>
      <entry value="2" name="LANDING_GEAR_SWITCH_LEG2"><description>Leg 2 (-y body FLU, +y FRD) pressed.</description></entry>
      <entry value="4" name="LANDING_GEAR_SWITCH_LEG3"><description>Leg 3 (-x) pressed.</description></entry>
      <entry value="8" name="LANDING_GEAR_SWITCH_LEG4"><description>Leg 4 (+y body FLU, -y FRD) pressed.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="54000" name="LANDING_GEAR_SWITCHES">
      <description>States of the landing-gear limit switches (hysteresis applied by the switch hardware), sent with every HIL_SENSOR sample.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (simulation time in lockstep).</field>
      <field type="uint8_t" name="states" enum="LANDING_GEAR_SWITCH_FLAGS" display="bitmask">Pressed switches.</field>
    </message>
    <!-- PROTOCOL_VERSION as MAVLink's minimal.xml defines it (work in progress there, so absent
         from pymavlink's shipped copy): the answer to MAV_CMD_REQUEST_PROTOCOL_VERSION (519). -->
    <message id="300" name="PROTOCOL_VERSION">
      <description>Version and capability of protocol version. This message can be requested with MAV_CMD_REQUEST_MESSAGE and is used as part of the handshaking to establish which MAVLink version should be used on the network. Every node should respond to a request for PROTOCOL_VERSION to enable the handshaking. Library implementers should consider adding this into the default decoding state machine to allow the protocol core to respond directly.</description>
      <field type="uint16_t" name="version">Currently active MAVLink version number * 100: v1.0 is 100, v2.0 is 200, etc.</field>
      <field type="uint16_t" name="min_version">Minimum MAVLink version supported</field>
      <field type="uint16_t" name="max_version">Maximum MAVLink version supported (set to the same value as version by default)</field>
      <field type="uint8_t[8]" name="spec_version_hash">The first 8 bytes (not characters printed in hex!) of the git hash.</field>
      <field type="uint8_t[8]" name="library_version_hash">The first 8 bytes (not characters printed in hex!) of the git hash.</field>
    </message>
  </messages>
</mavlink>
