<?xml version="1.0"?>
<!--
  aerial_manipulation: the project's MAVLink dialect, for what common.xml lacks.
  Message ids and command numbers come from the block 45000-45099, unused by every dialect bundled
  with pymavlink 2.4.50. Frames: local positions are NED metres from the local origin, attitudes
  quaternions (w, x, y, z) rotating body/end-effector vectors into NED, angles ZYX Euler.
-->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>45</dialect>
  <enums>
    <enum name="EE_STATUS">
      <description>What the end-effector controller is doing.</description>
      <entry value="0" name="EE_STATUS_IDLE"><description>No end-effector target: the arm holds its joints.</description></entry>
      <entry value="1" name="EE_STATUS_MOVING"><description>Moving towards the target.</description></entry>
      <entry value="2" name="EE_STATUS_REACHED"><description>Within the acceptance radius of the target.</description></entry>
      <entry value="3" name="EE_STATUS_UNREACHABLE"><description>Target rejected: outside the workspace or the geofence.</description></entry>
    </enum>
    <enum name="EE_TARGET_TYPEMASK" bitmask="true">
      <description>Fields of SET_END_EFFECTOR_POSITION_TARGET to ignore.</description>
      <entry value="1" name="EE_TARGET_TYPEMASK_YAW_IGNORE"><description>Keep the current end-effector yaw.</description></entry>
      <entry value="2" name="EE_TARGET_TYPEMASK_PITCH_IGNORE"><description>Keep the current end-effector pitch.</description></entry>
    </enum>
    <enum name="MAV_CMD">
      <entry value="45080" name="MAV_CMD_NAV_END_EFFECTOR_WAYPOINT" hasLocation="true" isDestination="true">
        <description>Move the end-effector to a point and hold it there; the onboard CLIK resolves quadrotor position, yaw and arm joints. Frame MAV_FRAME_LOCAL_NED (x, y, z in metres NED) or a global frame (latitude, longitude, altitude).</description>
        <param index="1" label="Hold" units="s" minValue="0">Time to hold at the point once reached.</param>
        <param index="2" label="Accept Radius" units="m" minValue="0">Acceptance radius of the end-effector position (0: the autopilot's default).</param>
        <param index="3" label="Pitch" units="deg">End-effector pitch (NaN: keep the current one).</param>
        <param index="4" label="Yaw" units="deg">End-effector yaw (NaN: keep the current one).</param>
        <param index="5" label="Latitude/X">Latitude (global frames, degE7 in MISSION_ITEM_INT) or north (m, local).</param>
        <param index="6" label="Longitude/Y">Longitude (global frames) or east (m, local).</param>
        <param index="7" label="Altitude/Z" units="m">Altitude (global frames) or down (m, local).</param>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="45000" name="ARM_JOINT_STATE">
      <description>Arm joint encoder readings (from the plant's encoders, or the autopilot's view of them).</description>
      <field type="uint64_t" name="time_usec" units="us">Sample time (the HIL_SENSOR clock in simulation).</field>
      <field type="uint8_t" name="joint_count">Number of joints in use (the rest of each array is NaN).</field>
      <field type="float[4]" name="position" units="rad">Joint angles; positive lowers the link.</field>
      <field type="float[4]" name="velocity" units="rad/s">Joint rates.</field>
      <field type="float[4]" name="effort" units="N.m">Joint torques (NaN if unknown).</field>
    </message>
    <message id="45001" name="END_EFFECTOR_STATE">
      <description>End-effector pose, target and error.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp.</field>
      <field type="float[3]" name="position" units="m">End-effector position, local NED.</field>
      <field type="float[4]" name="q">End-effector attitude (w, x, y, z), end-effector frame to NED.</field>
      <field type="float[3]" name="target" units="m">Target position, local NED (NaN if none).</field>
      <field type="float" name="target_yaw" units="rad">Target yaw (NaN if none).</field>
      <field type="float" name="target_pitch" units="rad">Target pitch (NaN if none).</field>
      <field type="float" name="position_error" units="m">Norm of the position error (NaN if no target).</field>
      <field type="float" name="attitude_error" units="rad">Attitude error about the controllable axes (NaN if no target).</field>
      <field type="uint8_t" name="status" enum="EE_STATUS">What the end-effector controller is doing.</field>
    </message>
    <message id="45002" name="SET_END_EFFECTOR_POSITION_TARGET">
      <description>Offboard end-effector setpoint; stream it (at least 2 Hz) before and while in OFFBOARD mode.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Sender's time since boot.</field>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint8_t" name="coordinate_frame" enum="MAV_FRAME">MAV_FRAME_LOCAL_NED (x, y, z used) or MAV_FRAME_GLOBAL_INT / MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (lat_int, lon_int, z as altitude used).</field>
      <field type="uint16_t" name="type_mask" enum="EE_TARGET_TYPEMASK" display="bitmask">Fields to ignore.</field>
      <field type="float" name="x" units="m">North (local frame).</field>
      <field type="float" name="y" units="m">East (local frame).</field>
      <field type="float" name="z" units="m">Down (local frame) or altitude (global frames, up).</field>
      <field type="int32_t" name="lat_int" units="degE7">Latitude (global frames).</field>
      <field type="int32_t" name="lon_int" units="degE7">Longitude (global frames).</field>
      <field type="float" name="yaw" units="rad">End-effector yaw.</field>
      <field type="float" name="pitch" units="rad">End-effector pitch.</field>
    </message>
    <message id="45003" name="SIM_GROUND_TRUTH">
      <description>Simulation only: full-precision ground truth of the quadrotor body and the arm joints, sent by the plant only after a SET_MESSAGE_INTERVAL for this id (PX4 never asks; it uses HIL_STATE_QUATERNION, whose integer position and velocity fields are too coarse for millimetre control).</description>
      <field type="uint64_t" name="time_usec" units="us">Sample time (the HIL_SENSOR clock).</field>
      <field type="float[3]" name="position" units="m">Body origin, local NED.</field>
      <field type="float[3]" name="velocity" units="m/s">Body origin velocity, NED.</field>
      <field type="float[3]" name="acceleration" units="m/s/s">Body origin acceleration, NED.</field>
      <field type="float[4]" name="q">Body attitude (w, x, y, z), FRD to NED.</field>
      <field type="float[3]" name="angular_velocity" units="rad/s">Body rates, FRD.</field>
      <field type="float[4]" name="joint_position" units="rad">Arm joint angles (NaN where no joint).</field>
      <field type="float[4]" name="joint_velocity" units="rad/s">Arm joint rates (NaN where no joint).</field>
    </message>
  </messages>
</mavlink>
